"""Markdown report of evaluated policies, set beside the paper's Table 1, Table 2 and Table A.2.

`myodex eval` writes one JSON document per evaluated policy, in the format its writer defines
(`myodex_warp.training.eval_format`, the contract between the evaluator and every analysis); `load_eval`
checks it.

The report groups documents into policies: `expert` and `scratch` documents form "Expert", `student` documents
"Student", `prior` documents "<label> prior" and `finetune` documents "<label>". Only documents with
`noise_mm` 0 enter the tables (noisy ones are for `noise.plot_noise_sweep`). Table 1 takes the held-out tasks
(the split `heldout43`); its MyoDex row is the fine-tuned policy labelled "MyoDex" or "MyoDex-14". Table 2
takes the fine-tuned policies labelled "MyoDex-<n>" on the tasks all of them were evaluated on.

`myodex report --runs DIR...` finds the eval documents anywhere under run directories (other JSON files, such
as `config.json`, are skipped) and links every PNG under them (`curve.png`, `noise.png`, `vaf.png`, ...).
"""

from __future__ import annotations

import json
import math
import os
import re
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from myodex_warp.errors import MyoDexError, unknown_value
from myodex_warp.sim.mount import MountCfg
from myodex_warp.tasks import registry
from myodex_warp.training.eval_format import EVAL_FORMAT, KINDS, SOLVED_SUCCESS, TARGETS

MYODEX_LABELS = ("MyoDex", "MyoDex-14")
_VARIANT = re.compile(r"MyoDex-(\d+)")
MISSING = "—"

# The paper's Table 1 (43 held-out tasks): solved, success and iterations to solve, as printed.
PAPER_TABLE1 = {
  "Expert": ("22/43", "0.69 ± 0.30", "5.7k ± 1.5k"),
  "Student": ("13/43", "0.54 ± 0.35", "7.7k ± 1.9k"),
  "MyoDex": ("37/43", "0.89 ± 0.25", "1.9k ± 2.1k"),
}
# The paper's Table 2 (priors from 6, 14 and 18 pretraining tasks, fine-tuned on 39 tasks): solved, success.
PAPER_TABLE2 = {
  "MyoDex-6": ("28/39", "0.78 ± 0.32"),
  "MyoDex-14": ("37/39", "0.92 ± 0.21"),
  "MyoDex-18": ("34/39", "0.91 ± 0.20"),
}

_TOP = {
  "checkpoint": str,
  "kind": str,
  "label": str,
  "samples": int,
  "iterations": int,
  "episodes": int,
  "noise_mm": float,
  "tasks": dict,
  "mean": dict,
}
_TASK = {"success": float, "error": float, "orientation": float, "solved": bool, "episodes": int}
_TASK_OPTIONAL = {"samples_to_solve": int, "iterations_to_solve": int, "lifted": float}
_MEAN = {"success": float, "error": float, "orientation": float, "solved": int, "num_tasks": int}
_MEAN_OPTIONAL = {"lifted": float}


def _type_ok(value: object, kind: type) -> bool:
  """Whether a JSON value has type `kind`; an integer is a valid float, a boolean is not a number."""
  if kind is bool:
    return isinstance(value, bool)
  if isinstance(value, bool):
    return False
  if kind is float:
    return isinstance(value, (int, float)) and math.isfinite(value)
  return isinstance(value, kind)


def _check_fields(where: str, obj: dict, fields: dict[str, type], optional: dict[str, type] | None = None) -> None:
  """Checks that `obj` has `fields` and, unless null, `optional` ones of the given types.

  Every number of the format is a count or a magnitude, so negative numbers are rejected too.
  """
  for key, kind in {**fields, **(optional or {})}.items():
    required = key in fields
    if required and key not in obj:
      raise MyoDexError(f"{where}: missing {key!r}")
    value = obj.get(key)
    if value is None and not required:
      continue
    if not _type_ok(value, kind):
      raise MyoDexError(f"{where}: {key!r} must be {kind.__name__}{'' if required else ' or null'}, got {value!r}")
    if kind in (int, float) and value < 0:
      raise MyoDexError(f"{where}: {key!r} must not be negative, got {value!r}")


def load_eval(path: str | Path) -> dict:
  """Reads and checks an eval document (format in the module docstring); optional task fields become null.

  Raises MyoDexError naming the file and the first problem found.
  """
  path = Path(path)
  try:
    doc = json.loads(path.read_text())
  except OSError as error:
    raise MyoDexError(f"{path}: cannot read eval file ({error.strerror})") from None
  except json.JSONDecodeError as error:
    raise MyoDexError(f"{path}: not JSON ({error})") from None
  if not isinstance(doc, dict) or doc.get("format") != EVAL_FORMAT:
    found = doc.get("format") if isinstance(doc, dict) else type(doc).__name__
    raise MyoDexError(f"{path}: not an eval document; expected format {EVAL_FORMAT!r}, got {found!r}")
  _check_fields(str(path), doc, _TOP, {"targets": str, "actions": dict, "mount": dict})
  # Documents from before the action mapping and the mount were recorded were trained and evaluated with MyoSuite's.
  doc["actions"] = doc.get("actions") or {"arm": "absolute"}
  doc["mount"] = doc.get("mount") or {}
  try:
    MountCfg(**doc["mount"])
  except (TypeError, MyoDexError) as error:
    raise MyoDexError(f"{path}: 'mount' {doc['mount']!r} is not an arm mount ({error})") from None
  doc["targets"] = doc.get("targets") or "myosuite"
  if doc["targets"] not in TARGETS:
    raise MyoDexError(f"{path}: {unknown_value('targets', doc['targets'], TARGETS)}")
  if doc["kind"] not in KINDS:
    raise MyoDexError(f"{path}: {unknown_value('kind', doc['kind'], KINDS)}")
  if not doc["label"]:
    raise MyoDexError(f"{path}: 'label' is empty; name the policy, e.g. 'MyoDex-14'")
  if not doc["tasks"]:
    raise MyoDexError(f"{path}: 'tasks' is empty")
  for task, entry in doc["tasks"].items():
    where = f"{path}: task {task!r}"
    if not isinstance(entry, dict):
      raise MyoDexError(f"{where}: must be an object of metrics, got {entry!r}")
    _check_fields(where, entry, _TASK, _TASK_OPTIONAL)
    if not 0.0 <= entry["success"] <= 1.0:
      raise MyoDexError(f"{where}: 'success' must be in [0, 1], got {entry['success']}")
    for key in _TASK_OPTIONAL:
      entry.setdefault(key, None)
    if entry["lifted"] is not None and entry["lifted"] > 1.0:
      raise MyoDexError(f"{where}: 'lifted' must be in [0, 1], got {entry['lifted']}")
  _check_fields(f"{path}: 'mean'", doc["mean"], _MEAN, _MEAN_OPTIONAL)
  doc["mean"].setdefault("lifted", None)
  if doc["mean"]["num_tasks"] != len(doc["tasks"]):
    raise MyoDexError(f"{path}: 'mean.num_tasks' is {doc['mean']['num_tasks']} but {len(doc['tasks'])} tasks are listed")
  solved = sum(entry["solved"] for entry in doc["tasks"].values())
  if doc["mean"]["solved"] != solved:
    raise MyoDexError(f"{path}: 'mean.solved' is {doc['mean']['solved']} but {solved} tasks are marked solved (it counts them)")
  return doc


@dataclass(frozen=True)
class Evaluation:
  """One eval document and the file it came from."""

  path: Path
  doc: dict

  @property
  def policy(self) -> str:
    """The policy this document reports on, as the report groups them (module docstring)."""
    kind, label = self.doc["kind"], self.doc["label"]
    if kind in ("expert", "scratch"):
      return "Expert"
    if kind == "student":
      return "Student"
    return f"{label} prior" if kind == "prior" else label


def _natural(text: str) -> list:
  """Sort key that orders `MyoDex-6` before `MyoDex-14`."""
  return [int(part) if part.isdigit() else part for part in re.split(r"(\d+)", text)]


def _policy_order(policy: str) -> tuple:
  """Sort key of policies in reports: experts, the student, fine-tuned policies, then priors."""
  rank = {"Expert": 0, "Student": 1}.get(policy, 3 if policy.endswith(" prior") else 2)
  return (rank, _natural(policy))


def merge_tasks(evaluations: Sequence[Evaluation], what: str) -> dict[str, dict]:
  """The task entries of `evaluations` of one policy (`what` names it in errors): task -> entry.

  A task may be reported once; a second report raises MyoDexError naming both files.
  """
  tasks: dict[str, dict] = {}
  sources: dict[str, Path] = {}
  for evaluation in evaluations:
    for task, entry in evaluation.doc["tasks"].items():
      if task in sources:
        raise MyoDexError(
          f"task {task!r} of {what} is reported by both {sources[task]} and {evaluation.path}; pass one evaluation per task"
        )
      sources[task] = evaluation.path
      tasks[task] = entry
  return tasks


def policy_tasks(evaluations: Sequence[Evaluation]) -> dict[str, dict[str, dict]]:
  """Per policy, its task entries at no noise: policy -> task -> entry, policies in report order."""
  groups: dict[str, list[Evaluation]] = {}
  for evaluation in evaluations:
    if evaluation.doc["noise_mm"] == 0:
      groups.setdefault(evaluation.policy, []).append(evaluation)
  return {policy: merge_tasks(groups[policy], f"policy {policy!r}") for policy in sorted(groups, key=_policy_order)}


def si(value: float) -> str:
  """A count in the paper's style: 1880 -> 1.9k, 7700000 -> 7.7M."""
  for scale, suffix in ((1e9, "G"), (1e6, "M"), (1e3, "k")):
    if abs(value) >= scale:
      return f"{value / scale:.1f}{suffix}"
  return f"{value:.0f}"


def _mean_std(values: Sequence[float], fmt) -> str:
  return f"{fmt(np.mean(values))} ± {fmt(np.std(values))}" if values else MISSING


def markdown_row(cells: Sequence[object]) -> str:
  return "| " + " | ".join(str(cell) for cell in cells) + " |"


def markdown_table(header: Sequence[str], rows: Sequence[Sequence[object]]) -> list[str]:
  return [markdown_row(header), markdown_row(["---"] * len(header)), *(markdown_row(r) for r in rows)]


def _stats(entries: Sequence[dict]) -> tuple[str, str, str, str]:
  """Solved (k/n), success (mean ± std), iterations and samples to solve (mean ± std over solved tasks)."""
  if not entries:
    return (MISSING,) * 4
  solved = [e for e in entries if e["solved"]]
  iterations = [e["iterations_to_solve"] for e in solved if e["iterations_to_solve"] is not None]
  samples = [e["samples_to_solve"] for e in solved if e["samples_to_solve"] is not None]
  return (
    f"{len(solved)}/{len(entries)}",
    _mean_std([e["success"] for e in entries], lambda v: f"{v:.2f}"),
    _mean_std(iterations, si),
    _mean_std(samples, si),
  )


def table1(policies: dict[str, dict[str, dict]]) -> list[str]:
  """Table 1: held-out tasks per baseline, beside the paper's numbers (Markdown lines)."""
  heldout = {task.name for task in registry.split("heldout43")}
  sources = {"Expert": ("Expert",), "Student": ("Student",), "MyoDex": MYODEX_LABELS}
  rows = []
  for name, members in sources.items():
    present = [policy for policy in members if policy in policies]
    if len(present) > 1:
      raise MyoDexError(f"fine-tuned policies labelled {' and '.join(present)} are both given; Table 1's MyoDex row takes one")
    entries = [entry for policy in present for task, entry in policies[policy].items() if task in heldout]
    rows.append([name, *_stats(entries), *PAPER_TABLE1[name]])
  header = ["Based on", "Solved", "Success", "Iter. to solve", "Samples to solve"]
  return markdown_table(header + ["Paper solved", "Paper success", "Paper iter. to solve"], rows)


def table2(policies: dict[str, dict[str, dict]]) -> list[str]:
  """Table 2: priors from different pretraining sets, on the tasks all present variants share (Markdown lines)."""
  variants = sorted({p for p in policies if _VARIANT.fullmatch(p)} | set(PAPER_TABLE2), key=_natural)
  present = [v for v in variants if v in policies]
  common = set.intersection(*(set(policies[v]) for v in present)) if present else set()
  rows = []
  for variant in variants:
    entries = [policies[variant][task] for task in sorted(common)] if variant in policies else []
    solved, success = _stats(entries)[:2]
    rows.append([variant, solved, success, *PAPER_TABLE2.get(variant, (MISSING, MISSING))])
  return markdown_table(["Prior", "Solved", "Success", "Paper solved", "Paper success"], rows)


def _task_order(names: set[str]) -> list[str]:
  """Tasks in MyoSuite's registry order (the paper's 57 first), unknown names last."""
  known = [task.name for task in registry.all_tasks() if task.name in names]
  return known + sorted(names - set(known))


def _task_set(task: str) -> str:
  """Whether `task` is a pretraining or held-out task of the paper, another MyoDM task, or unknown."""
  try:
    splits = registry.splits_of(registry.get_task(task))
  except MyoDexError:
    return MISSING
  return "pretrain" if "pretrain14" in splits else "held-out" if "heldout43" in splits else "other"


def _task_cells(entry: dict | None) -> list[str]:
  """The five per-task cells of one policy: S, E (mm), O (rad), solved, iterations to solve."""
  if entry is None:
    return [MISSING] * 5
  iterations = entry["iterations_to_solve"]
  return [
    f"{entry['success']:.2f}",
    f"{1000 * entry['error']:.1f}",
    f"{entry['orientation']:.2f}",
    "yes" if entry["solved"] else "no",
    MISSING if iterations is None else str(iterations),
  ]


def paper_table_a2() -> dict[str, dict]:
  """The paper's Table A.2 by task (`tasks/paper_table_a2.json`: success at 1k, 2k, 3k iterations and the
  iterations to reach 0.8, MyoDex-based and expert)."""
  return json.loads((registry.TASKS_DIR / "paper_table_a2.json").read_text())["tasks"]


def _paper_cells(entry: dict | None) -> list[str]:
  """The paper's cells of one task: success at 3k iterations, iterations to solve (MyoDex-based, expert)."""
  if entry is None:
    return [MISSING] * 3
  solve = [MISSING if entry[k] is None else str(entry[k]) for k in ("iterations_to_solve", "expert_iterations_to_solve")]
  return [f"{entry['success_3k']:.2f}", *solve]


def task_table(policies: dict[str, dict[str, dict]]) -> list[str]:
  """Per-task table in the manner of Table A.2: S, E (mm), O (rad), solved and iterations to solve per policy,
  then the paper's success at 3k iterations and its iterations to solve, MyoDex-based and expert."""
  tasks = _task_order({task for entries in policies.values() for task in entries})
  columns = ("S", "E (mm)", "O (rad)", "solved", "it. to solve")
  paper = paper_table_a2()
  header = ["Task", "Set"] + [f"{policy} {column}" for policy in policies for column in columns]
  header += ["paper S @3k it.", "paper it. to solve", "paper expert it. to solve"]
  rows = [
    [task, _task_set(task)]
    + [cell for entries in policies.values() for cell in _task_cells(entries.get(task))]
    + _paper_cells(paper.get(task))
    for task in tasks
  ]
  return markdown_table(header, rows)


def _inputs_table(evaluations: Sequence[Evaluation], base: Path) -> list[str]:
  rows = [
    [
      _relative(e.path, base),
      e.doc["kind"],
      e.doc["label"],
      e.doc["checkpoint"],
      si(e.doc["iterations"]),
      si(e.doc["samples"]),
      f"{e.doc['noise_mm']:g}",
      e.doc["targets"],
      e.doc["actions"].get("arm", "absolute"),
      MountCfg(**e.doc["mount"]).describe(),
      len(e.doc["tasks"]),
      f"{np.mean([t['success'] for t in e.doc['tasks'].values()]):.2f}",
    ]
    for e in evaluations
  ]
  return markdown_table(["File", "Kind", "Label", "Checkpoint", "Iterations", "Samples", "Noise (mm)", "Targets", "Arm actions", "Mount", "Tasks", "Mean S"], rows)


def _relative(path: Path, base: Path) -> str:
  return Path(os.path.relpath(Path(path).resolve(), base.resolve())).as_posix()


def make_report(eval_files: Sequence[Path], out: Path, figures: Sequence[Path] = ()) -> Path:
  """Writes the Markdown report of `eval_files` to `out`, linking `figures` (PNG files) relative to it."""
  if not eval_files:
    raise MyoDexError("no eval files given; pass run directories (--runs) or the JSON files written by `myodex eval`")
  out = Path(out)
  missing = [str(f) for f in figures if not Path(f).is_file()]
  if missing:
    raise MyoDexError(f"figures not found: {', '.join(missing)}")
  evaluations = [Evaluation(Path(f), load_eval(f)) for f in eval_files]
  policies = policy_tasks(evaluations)
  base = out.parent
  lines = [
    "# MyoDex evaluation report",
    "",
    "A task is solved when its success S (fraction of steps with object position error below 1 cm) is at least "
    f"{SOLVED_SUCCESS}. Policies missing from a table show {MISSING}.",
    "",
    "## Evaluations",
    "",
    *_inputs_table(evaluations, base),
    "",
    "## Table 1: transfer to the held-out tasks",
    "",
    "Held-out tasks are the split `heldout43`. Success is the mean ± std over the evaluated held-out tasks; "
    "iterations and samples to solve are over the solved tasks that record them. "
    f"The MyoDex row is the policy fine-tuned from the prior labelled {' or '.join(MYODEX_LABELS)}.",
    "",
    *table1(policies),
    "",
    "## Table 2: priors from different pretraining sets",
    "",
    "Fine-tuned policies labelled MyoDex-<n>, on the tasks every present variant was evaluated on (the paper: 39 tasks).",
    "",
    *table2(policies),
    "",
    "## Per-task results (cf. Table A.2)",
    "",
    "S success, E mean position error (mm), O mean orientation error (rad), iterations until S first reached 0.8; "
    "the last three columns are the paper's Table A.2: success after 3k iterations and the iterations until 0.8, "
    "MyoDex-based and expert (— where it printed '-').",
    "",
    *task_table(policies),
  ]
  if figures:
    lines += ["", "## Figures"]
    for figure in figures:
      lines += ["", f"![{Path(figure).stem}]({_relative(Path(figure), base)})"]
  out.parent.mkdir(parents=True, exist_ok=True)
  out.write_text("\n".join(lines) + "\n")
  return out


def _is_eval(path: Path) -> bool:
  """Whether `path` claims to be an eval document; `load_eval` checks the rest."""
  try:
    doc = json.loads(path.read_text())
  except (OSError, UnicodeDecodeError, json.JSONDecodeError):
    return False
  return isinstance(doc, dict) and doc.get("format") == EVAL_FORMAT


def find_run_files(runs: Sequence[Path]) -> tuple[list[Path], list[Path]]:
  """The eval documents and PNG figures anywhere under the run directories `runs`, each list sorted per run.

  A run without eval documents (a training run whose evaluation went elsewhere) still gives its figures.
  """
  evals: list[Path] = []
  figures: list[Path] = []
  for run in map(Path, runs):
    if not run.is_dir():
      raise MyoDexError(f"run directory {run} not found")
    evals += sorted(path for path in run.rglob("*.json") if _is_eval(path))
    figures += sorted(run.rglob("*.png"))
  return evals, figures


def _unique(paths: Sequence[Path]) -> list[Path]:
  """`paths` without repeats of the same file, so that a file named and also found under a run counts once."""
  seen: dict[Path, Path] = {}
  for path in paths:
    seen.setdefault(Path(path).resolve(), Path(path))
  return list(seen.values())


@dataclass
class ReportArgs:
  """Markdown report of evaluations beside the paper's tables, with figures."""

  runs: tuple[Path, ...] = ()
  """Run directories: every eval document under them is reported and every PNG under them linked."""
  evals: tuple[Path, ...] = ()
  """Eval JSON files written by `myodex eval`, in addition to those found under --runs."""
  out: Path = Path("runs/report.md")
  figures: tuple[Path, ...] = ()
  """PNG files to link at the end of the report, in addition to those found under --runs."""


def main(args: ReportArgs) -> Path:
  """Writes the report of the given eval files and those found under the run directories."""
  run_evals, run_figures = find_run_files(args.runs)
  return make_report(_unique([*args.evals, *run_evals]), args.out, _unique([*args.figures, *run_figures]))
