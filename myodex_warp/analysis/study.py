"""`myodex study`: a recipe study's table and curves from its run directories.

One row per run: its settings as flags over the preset it started from, the card it trained on, the samples and
minutes of training, and S, E, O and the solved tasks of its latest evaluated checkpoint (`myodex eval`, never
training's logs); a second table gives each task's S/E/O per run. The curves put S and E against samples and
against minutes of training: lines are training's stochastic episodes from the pre-grasp (`metrics.jsonl`),
markers the deterministic evaluations of the run's checkpoints, each at the samples it was trained on.

    myodex study --runs runs/recipes/base runs/recipes/rsi --out docs/bench/recipes

writes `<out>.md`, `<out>.json` and `<out>.png`.
"""

from __future__ import annotations

import dataclasses
import json
import shutil
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

from matplotlib.figure import Figure

from myodex_warp.analysis.report import MISSING, find_run_files, load_eval, markdown_table, si
from myodex_warp.errors import MyoDexError, unknown_value
from myodex_warp.figures import save_figure
from myodex_warp.files import atomic_write_text
from myodex_warp.training import config as cfg_lib
from myodex_warp.training.finetune import FinetuneCfg
from myodex_warp.training.runner import METRICS, read_jsonl, write_weights

# Fields that name the run or where it is written, not how it learns, the environment's copies of the top-level
# device and seed (`config.resolved`), whose own flags are listed instead, and what a fine-tune's summary reports.
_BOOKKEEPING = {
  "resume", "preset", "kind", "runner.run_name", "runner.log_root", "runner.save_interval", "runner.logger",
  "env.cache_dir", "env.device", "env.seed", "budgets", "solve_success",
}

# The defaults of the fields a run from a checkpoint adds, so that a setting left at its default is no flag: a
# multi-task run from scratch has the prior "", a fine-tune always a prior, which is then shown.
_FINETUNE_DEFAULTS = {"noise_std": FinetuneCfg.noise_std, "prior": ""}


def _flat(tree: dict, prefix: str = "") -> dict[str, object]:
  out: dict[str, object] = {}
  for key, value in tree.items():
    if isinstance(value, dict):
      out.update(_flat(value, f"{prefix}{key}."))
    else:
      out[prefix + key] = tuple(value) if isinstance(value, list) else value
  return out


def _flag(key: str, value: object) -> str:
  """The command-line flag that sets config field `key` (dotted) to `value`, as tyro spells it: a boolean is
  `--a.b` or `--a.no-b`, a tuple its values one after another."""
  *parents, name = key.replace("_", "-").split(".")
  if isinstance(value, bool):
    return "--" + ".".join([*parents, name if value else f"no-{name}"])
  shown = " ".join(str(v) for v in value) if isinstance(value, tuple) else str(value)
  return f"--{'.'.join([*parents, name])} {shown}"


def recipe_flags(config: dict) -> tuple[str, list[str]]:
  """The preset a run's config.json started from and its settings that differ from it, as command-line flags.

  A config without a recorded preset is read against the preset it differs least from. Fields the presets do not
  have are flags too: a fine-tune's `--prior`, the checkpoint it started from, and its `--noise-std` where set.
  """
  flat = _flat(config)
  tasks = tuple(config["env"]["tasks"])
  presets = {name: _flat(dataclasses.asdict(factory(tasks))) for name, factory in cfg_lib.PRESETS.items()}

  def changes(name: str) -> list[str]:
    base = {**_FINETUNE_DEFAULTS, **presets[name]}
    keys = [k for k in flat if k not in _BOOKKEEPING and (k not in base or base[k] != flat[k])]
    return [_flag(k, flat[k]) for k in keys]

  name = config.get("preset") or min(presets, key=lambda n: len(changes(n)))
  if name not in presets:
    raise unknown_value("preset", name, presets)
  return name, changes(name)


@dataclass
class StudyRun:
  """One run of the study: where it is, how it trained, and its evaluations ordered by samples."""

  path: Path
  config: dict
  versions: dict
  metrics: list[dict]
  evals: list[dict]

  @property
  def name(self) -> str:
    """The directory's name; a learner of a group (`train/learners.py`, whose directory holds the group's
    config.json) is named with its group, `GROUP/LEARNER`, since two groups hold learners of the same name."""
    return f"{self.path.parent.name}/{self.path.name}" if (self.path.parent / "config.json").is_file() else self.path.name

  @property
  def hardware(self) -> str:
    return self.versions.get("hardware", MISSING)

  @property
  def samples(self) -> int:
    return int(self.metrics[-1]["samples"]) if self.metrics else 0

  @property
  def minutes(self) -> float:
    return float(self.metrics[-1]["wall_time"]) / 60.0 if self.metrics else 0.0

  @property
  def best_eval(self) -> dict | None:
    """The evaluation of highest mean S, of lowest mean E among equals, the later among those; None if none."""
    if not self.evals:
      return None
    return max(reversed(self.evals), key=lambda d: (d["mean"]["success"], -d["mean"]["error"]))

  def minutes_at(self, samples: int) -> float:
    """Minutes of training when the run had done `samples` (its first metrics line at or past them)."""
    for record in self.metrics:
      if record["samples"] >= samples:
        return float(record["wall_time"]) / 60.0
    return self.minutes


def load_run(path: str | Path) -> StudyRun:
  """Reads a run directory: config.json, versions.json, metrics.jsonl and every eval document under it."""
  path = Path(path)
  config_path = path / "config.json"
  if not config_path.is_file():
    raise MyoDexError(f"{path}: no config.json; give run directories written by training")
  versions_path = path / "versions.json"
  versions = json.loads(versions_path.read_text()) if versions_path.is_file() else {}
  eval_paths, _ = find_run_files([path])
  docs = [load_eval(p) for p in eval_paths]
  evals = sorted((d for d in docs if d["noise_mm"] == 0.0), key=lambda d: d["samples"])
  return StudyRun(path, json.loads(config_path.read_text()), versions, read_jsonl(path / METRICS), evals)


# What a run directory's record is made of, besides its checkpoints and eval documents.
_RECORD = ("metrics.jsonl", "config.json", "versions.json", "finetune.json")


def collect(run_dirs: Sequence[str | Path], root: str | Path, dest: str | Path, weights_only: bool, keep_best: bool) -> None:
  """Copies each run directory under `root` to the same place under `dest`: its record (config, versions,
  metrics, a fine-tune's summary), its eval documents and its `latest.pt`, and with `keep_best` also its
  best-scored checkpoint (`StudyRun.best_eval`), which a deterministic policy can lose again between two
  checkpoints. `weights_only` writes the checkpoints without Adam's state (`runner.write_weights`), a third of
  the size. A group's own config and versions (the directory above its learners') travel too. One process
  collects them all, since each start of Python imports torch and Warp for seconds."""
  root, dest = Path(root), Path(dest)
  run_dirs = [Path(run_dir) for run_dir in run_dirs]
  for run_dir in run_dirs:
    where = dest / run_dir.relative_to(root)
    where.mkdir(parents=True, exist_ok=True)
    for name in _RECORD:
      if (run_dir / name).is_file():
        shutil.copy2(run_dir / name, where / name)
    if (run_dir / "eval").is_dir():
      shutil.copytree(run_dir / "eval", where / "eval", dirs_exist_ok=True)
    kept = [run_dir / "latest.pt"] if (run_dir / "latest.pt").is_file() else []
    best = load_run(run_dir).best_eval if keep_best else None
    if best is not None:
      kept.append(Path(best["checkpoint"]))
      print(f"{run_dir}: best {best['checkpoint']}")
    for checkpoint in kept:
      if weights_only:
        write_weights(checkpoint, where / checkpoint.name)
      else:
        shutil.copy2(checkpoint, where / checkpoint.name)
  for group in {run_dir.parent for run_dir in run_dirs} - {root}:
    for name in ("config.json", "versions.json"):
      if (group / name).is_file():
        shutil.copy2(group / name, dest / group.relative_to(root) / name)


def _lifted_cell(entry: dict) -> str:
  # Documents written before the share of lifting episodes was measured have none.
  return MISSING if entry.get("lifted") is None else f"{entry['lifted']:.2f}"


def _mean_cells(doc: dict | None) -> list[str]:
  if doc is None:
    return [MISSING] * 5
  mean = doc["mean"]
  return [
    f"{mean['success']:.3f}",
    f"{1000 * mean['error']:.1f}",
    f"{mean['orientation']:.2f}",
    _lifted_cell(mean),
    f"{mean['solved']}/{mean['num_tasks']}",
  ]


def _best_cell(best: dict | None) -> str:
  return MISSING if best is None else f"{best['mean']['success']:.3f} at {si(best['samples'])}"


def summary(runs: Sequence[StudyRun]) -> list[dict]:
  """The study's rows: run, preset, flags, hardware, samples, minutes, its latest evaluation's means and tasks, and
  its best evaluation (`StudyRun.best_eval`): between two checkpoints a deterministic policy can lose what the
  next one regains, so the latest need not be the one to keep."""
  rows = []
  for run in runs:
    preset, flags = recipe_flags(run.config)
    last = run.evals[-1] if run.evals else None
    best = run.best_eval
    rows.append(
      {
        "run": run.name,
        "preset": preset,
        "flags": flags,
        "hardware": run.hardware,
        "samples": run.samples,
        "minutes": round(run.minutes, 2),
        "eval": None
        if last is None
        else {"checkpoint": last["checkpoint"], "samples": last["samples"], "episodes": last["episodes"], "mean": last["mean"], "tasks": last["tasks"]},
        "best": None if best is None else {"checkpoint": best["checkpoint"], "samples": best["samples"], "mean": best["mean"]},
      }
    )
  return rows


def markdown(rows: Sequence[dict], figure: str | None) -> str:
  """The study's Markdown: the runs' table, the per-task table and the curves."""
  lines = [
    "Every S, E (mm), O (rad), lifted (the share of episodes whose object rose 2 cm) and solved count is",
    "`myodex eval` of the run's latest evaluated checkpoint (deterministic actions from the pre-grasp); samples and",
    "minutes are those of training; best S is the highest of the run's evaluated checkpoints, at the samples it was",
    "trained on.",
    "",
  ]
  runs_table = []
  for row in rows:
    flags = " ".join(row["flags"]) or "(the preset)"
    runs_table.append(
      [
        row["run"], f"`--preset {row['preset']} {flags}`", row["hardware"], si(row["samples"]), f"{row['minutes']:.1f}",
        *_mean_cells(row["eval"]), _best_cell(row["best"]),
      ]  # fmt: skip
    )
  lines += markdown_table(["run", "settings", "card", "samples", "minutes", "S", "E", "O", "lifted", "solved", "best S"], runs_table)
  tasks = sorted({task for row in rows if row["eval"] for task in row["eval"]["tasks"]})
  if tasks:
    lines += ["", "Per task, S / E (mm) / O (rad) / lifted:", ""]
    task_rows = []
    for task in tasks:
      cells = [task]
      for row in rows:
        entry = row["eval"]["tasks"].get(task) if row["eval"] else None
        cells.append(
          MISSING
          if entry is None
          else f"{entry['success']:.2f} / {1000 * entry['error']:.0f} / {entry['orientation']:.2f} / {_lifted_cell(entry)}"
        )
      task_rows.append(cells)
    lines += markdown_table(["task", *(row["run"] for row in rows)], task_rows)
  if figure:
    lines += ["", f"![S and E against samples and minutes]({figure})"]
  return "\n".join(lines) + "\n"


def plot(runs: Sequence[StudyRun], path: Path) -> Path:
  """S and E against samples and against minutes of training, one colour a run (lines: training, markers: eval)."""
  fig = Figure(figsize=(11, 7.5))
  axes = fig.subplots(2, 2)
  for index, run in enumerate(runs):
    color = f"C{index % 10}"
    records = [r for r in run.metrics if r.get("mean_success") is not None]
    samples = [r["samples"] for r in records]
    minutes = [r["wall_time"] / 60.0 for r in records]
    # Training logs `mean_<metric>`, an evaluation `mean.<metric>`; errors are drawn in mm.
    for row, metric, scale in ((0, "success", 1.0), (1, "error", 1000.0)):
      values = [scale * r[f"mean_{metric}"] for r in records]
      axes[row, 0].plot(samples, values, color=color, alpha=0.6, label=f"{run.name} (training)")
      axes[row, 1].plot(minutes, values, color=color, alpha=0.6)
      evaluated = [(d["samples"], scale * d["mean"][metric]) for d in run.evals]
      if evaluated:
        xs, ys = zip(*evaluated)
        axes[row, 0].plot(xs, ys, "o", color=color, label=f"{run.name} (eval)")
        axes[row, 1].plot([run.minutes_at(x) for x in xs], ys, "o", color=color)
  for row, label in ((0, "success S"), (1, "position error E (mm)")):
    axes[row, 0].set_ylabel(label)
  for col, label in ((0, "samples"), (1, "minutes of training")):
    axes[1, col].set_xlabel(label)
  axes[0, 0].legend(fontsize=7)
  for ax in axes.flat:
    ax.grid(alpha=0.3)
  fig.tight_layout()
  return save_figure(fig, path)


@dataclass
class StudyArgs:
  """A recipe study's table and curves from its run directories."""

  runs: tuple[Path, ...]
  """Run directories (config.json, versions.json, metrics.jsonl, eval documents anywhere under them)."""
  out: Path = Path("runs/study")
  """Writes `<out>.md`, `<out>.json` and `<out>.png`."""


def main(args: StudyArgs) -> Path:
  if not args.runs:
    raise MyoDexError("no run directories given; pass --runs DIR [DIR ...]")
  runs = [load_run(path) for path in args.runs]
  out = Path(args.out)
  figure = plot(runs, out.with_suffix(".png"))
  rows = summary(runs)
  atomic_write_text(out.with_suffix(".json"), json.dumps(rows, indent=2))
  md = out.with_suffix(".md")
  atomic_write_text(md, markdown(rows, figure.name))
  print(md.read_text())
  return md
