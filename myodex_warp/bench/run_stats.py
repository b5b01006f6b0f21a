"""`myodex run-stats RUN...`: how long a training run took and how close its physics came to its buffers.

Read from the run directory alone (`config.json`, `metrics.jsonl`, `versions.json`), so it works on a copy of
a run brought back from another machine, and on a run that is still going or stopped early. A resumed run's
`metrics.jsonl` holds every process's iterations and its `wall_time` sums their training time; the processes'
startup (Python, the model, the kernels) is not in it.

For each group of worlds that MuJoCo Warp steps (`buffers.groups` of `metrics.jsonl`; one group when the
worlds step as one model) it gives the busiest physics step of any iteration beside the buffer it had: the
constraint rows of the busiest world against `njmax` (or `multiccd_njmax` for the worlds with several contacts
per pair), and the contacts and broadphase pairs of all the group's worlds against the `nconmax × num_envs`
slots each group has. MuJoCo C sizes its arena per step, so its runs have no slots and no rows to compare with.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated

import tyro

from myodex_warp.errors import MyoDexError
from myodex_warp.files import atomic_write_text
from myodex_warp.sim.physics import GROUP_NAMES, resolve_backend
from myodex_warp.tasks import registry
from myodex_warp.training import config as cfg_lib
from myodex_warp.training.config import TrainCfg
from myodex_warp.training.runner import from_dict, read_jsonl

RUN_FILES = ("config.json", "metrics.jsonl")


@dataclass
class RunStatsArgs:
  """Time, throughput, overflows and the busiest buffers of training runs, from their directories."""

  runs: Annotated[tuple[str, ...], tyro.conf.Positional]
  """Run directories (each holds `config.json` and `metrics.jsonl`)."""
  json: str | None = None
  """Also write the statistics as JSON to this file."""


def _iteration_s(record: dict) -> float:
  return record["collect_s"] + record["update_s"]


def _limits(cfg: TrainCfg, grouped: bool) -> dict[str, tuple[int | None, int | None]]:
  """(constraint rows a world, contact slots of the group) of each group name in `buffers`, None on MuJoCo C."""
  device = cfg.device if cfg.device is not None else cfg.env.device
  if resolve_backend(cfg.env.physics.backend, device) == "mujoco":
    return {}
  physics = cfg.env.physics
  slots = physics.nconmax * cfg.env.num_envs
  if grouped:
    return {name: (physics.rows(several), slots) for several, name in GROUP_NAMES.items()}
  objects = {task.object for task in registry.resolve(tuple(cfg.env.tasks))}
  return {"all": (physics.rows(several=all(physics.several_contacts(o) for o in objects)), slots)}


def _peaks(records: list[dict], name: str, limits: tuple[int | None, int | None] | None) -> dict:
  """The busiest step of any iteration in one group: each count's largest value and the iteration it came in."""
  def counts(record: dict) -> dict:
    return record["buffers"] if name == "all" else record["buffers"]["groups"][name]

  out: dict = {"group": name}
  for key in ("nefc_max", "ncon_max", "ncollision_max"):
    best = max(records, key=lambda r: counts(r)[key])
    out[key], out[key.replace("_max", "_iteration")] = counts(best)[key], best["iteration"]
  rows, slots = limits if limits is not None else (None, None)
  out["njmax"], out["slots"] = rows, slots
  # A group's report says whether it overflowed; one model's report is the iteration's own.
  out["overflowed_iterations"] = [r["iteration"] for r in records if counts(r).get("overflowed", r["overflowed"])]
  return out


def run_stats(run_dir: str | Path) -> dict:
  """The statistics of one run directory as a JSON-ready dict (see the module docstring)."""
  run_dir = Path(run_dir)
  missing = [name for name in RUN_FILES if not (run_dir / name).is_file()]
  if missing:
    raise MyoDexError(
      f"{str(run_dir)!r} is not a run directory: it lacks {', '.join(missing)}; give a directory that training "
      "wrote (runs/<run name>)"
    )
  cfg = from_dict(TrainCfg, json.loads((run_dir / "config.json").read_text()))
  records = read_jsonl(run_dir / "metrics.jsonl")
  if not records:
    raise MyoDexError(f"{str(run_dir / 'metrics.jsonl')!r} holds no iteration yet; run the training longer")
  versions_path = run_dir / "versions.json"
  versions = json.loads(versions_path.read_text()) if versions_path.is_file() else {}
  last = records[-1]
  # Runs from before several processes could train record no count; they had one.
  processes = last.get("processes", 1)
  total = cfg_lib.total_iterations(cfg, processes)
  remaining = max(total - last["iteration"], 0)
  stats = {
    "run": str(run_dir),
    "git": versions.get("git"),
    "resumes": [{"iteration": r["iteration"], "git": r.get("git")} for r in versions.get("resumes", [])],
    "tasks": list(cfg.env.tasks),
    "num_envs": cfg.env.num_envs,
    "num_steps_per_env": cfg.runner.num_steps_per_env,
    "iterations": last["iteration"],
    "total_iterations": total,
    "samples": last["samples"],
    "total_samples": total * cfg_lib.samples_per_iteration(cfg, processes),
    "training_s": last["wall_time"],
    "samples_per_s": last["samples"] / last["wall_time"],
    "first_samples_per_s": records[0]["samples_per_s"],
    "last_samples_per_s": last["samples_per_s"],
    # The pace of the last iteration, not of the first: an iteration costs more as the policy learns to touch
    # the objects, so this errs low where the cost still rises.
    "remaining_s_at_last_pace": remaining * _iteration_s(last),
    "overflowed_iterations": [r["iteration"] for r in records if r["overflowed"]],
  }
  stats["projected_training_s"] = stats["training_s"] + stats["remaining_s_at_last_pace"]
  if all("buffers" in r for r in records):
    grouped = "groups" in last["buffers"]
    limits = _limits(cfg, grouped)
    names = tuple(last["buffers"]["groups"]) if grouped else ("all",)
    stats["buffers"] = [_peaks(records, name, limits.get(name)) for name in names]
  return stats


def _of(count: int, limit: int | None) -> str:
  return f"{count:,}" if limit is None else f"{count:,} of {limit:,}"


def print_stats(stats: dict) -> None:
  s = stats
  print(f"run {s['run']} (git {(s['git'] or 'unknown')[:7]}): {s['iterations']} of {s['total_iterations']} iterations, "
        f"{s['samples']:,} of {s['total_samples']:,} samples ({s['num_envs']} worlds × {s['num_steps_per_env']} steps)")
  print(f"  training {s['training_s']:.1f} s ({s['training_s'] / 60:.1f} min), {s['samples_per_s']:,.0f} samples/s on the "
        f"whole; iteration 1 {s['first_samples_per_s']:,.0f}, iteration {s['iterations']} {s['last_samples_per_s']:,.0f}")
  for r in s["resumes"]:
    print(f"  resumed at iteration {r['iteration']} (git {(r['git'] or 'unknown')[:7]})")
  left = s["total_iterations"] - s["iterations"]
  if left > 0:
    print(f"  {left} iteration{'s' if left > 1 else ''} left, at the last one's pace: {s['remaining_s_at_last_pace']:.1f} s "
          f"more, {s['projected_training_s']:.1f} s ({s['projected_training_s'] / 60:.1f} min) of training in all")
  overflowed = s["overflowed_iterations"]
  print(f"  iterations whose physics buffers overflowed: {', '.join(map(str, overflowed)) if overflowed else 'none'}")
  if "buffers" not in s:
    return
  print("  the busiest physics step of any iteration (its iteration):")
  print(f"    {'group':<18} {'rows of the busiest world':>30} {'contacts, all its worlds':>30} {'broadphase pairs':>30}")
  for b in s["buffers"]:
    rows = f"{_of(b['nefc_max'], b['njmax'])} ({b['nefc_iteration']})"
    contacts = f"{_of(b['ncon_max'], b['slots'])} ({b['ncon_iteration']})"
    pairs = f"{_of(b['ncollision_max'], b['slots'])} ({b['ncollision_iteration']})"
    print(f"    {b['group']:<18} {rows:>30} {contacts:>30} {pairs:>30}")


def main(args: RunStatsArgs) -> list[dict]:
  if not args.runs:
    raise MyoDexError("no run directory given; give one or more, e.g. myodex run-stats runs/prior")
  stats = [run_stats(run) for run in args.runs]
  for s in stats:
    print_stats(s)
  if args.json:
    atomic_write_text(Path(args.json), json.dumps({"runs": stats}, indent=1))
  return stats
