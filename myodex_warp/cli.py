"""The `myodex` command line (also `python -m myodex_warp`).

  myodex assets fetch [--cache-dir D]          download, verify and extract the MyoSuite data archive
  myodex tasks [--split S] [--json]            list the tasks (MyoDM's; --family adroit or --split adroit_unseen: the Adroit's)
  myodex info TASK [--json]                    dimensions of a task's model
  myodex rollout --task T ... --out F.npz      run a policy, record reward terms, qpos, errors, dones
  myodex export-usd --task T ... --out F.usd   a rollout as a USD stage
  myodex render --task T ... --out F.mp4       a rollout as a video (.mp4) or animated GIF (.gif), target ghost and errors drawn
  myodex eval --checkpoint C ... --json OUT    success, error and orientation per task (--noise-mm 0,10,...)
  myodex synergy --checkpoint C... --out DIR   muscle synergies of rollouts: VAF and shared synergies
  myodex noise --evals F... --out F.png        success against observation noise
  myodex report --runs DIR... --out F.md       Markdown tables of evaluations beside the paper's, with figures
  myodex study --runs DIR... --out F           a recipe study: one row a run (flags, card, samples, minutes, eval S/E/O), S and E curves
  myodex bench                                 throughput of physics, env and training
  myodex profile-train                         where a PPO iteration's time goes: policy, env, physics, update
  myodex bench-learners [--tasks T...]         K learners in one process against K separate single-task runs
  myodex parity --checkpoint C ... --out F     whether --ccd-iterations N keeps success, error, orientation within seed noise
  myodex buffers [--tasks T...]                contacts and constraint rows of each reference grasp, against the gpu preset's buffers
  myodex run-stats RUN...                      a training run's time, overflows and busiest buffers, from its directory
  myodex peer-check [--tasks T...]            MyoSuite 2.12.2 itself (MuJoCo 3.6, own venv) against the env, step by step
  myodex compile-kernels [--arch 90]           a training preset's MuJoCo Warp kernels compiled for a GPU, here, with no GPU

Every command's flags come from a dataclass through tyro (`myodex COMMAND --help`). Bad input ends with one
line naming the bad value and what is accepted, and exit code 2; no traceback.
"""

from __future__ import annotations

import importlib
import json
import sys
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING, Annotated

import tyro

from myodex_warp.errors import MyoDexError

if TYPE_CHECKING:
  from myodex_warp.training.evaluate import CheckpointEval, EvalArgs


@dataclass
class AssetsArgs:
  """Download MyoSuite 2.12.2's wheel, verify its sha256 and extract the scene files into the cache."""

  action: Annotated[str, tyro.conf.Positional] = "fetch"
  """Only `fetch`."""
  cache_dir: str | None = None
  """Cache directory (default: $MYODEX_WARP_CACHE or ~/.cache/myodex-warp)."""


def assets_main(args: AssetsArgs) -> None:
  from myodex_warp.sim import assets

  if args.action != "fetch":
    raise MyoDexError(f"unknown assets action {args.action!r}; accepted: fetch")
  print(assets.fetch(args.cache_dir))


@dataclass
class TasksArgs:
  """List the tasks of a family or a split, one record per task."""

  split: str | None = None
  """Only the tasks of this split (pretrain14, heldout43, paper57, all90; adroit_pretrain14, adroit_unseen,
  adroit43)."""
  family: str = "myodm"
  """Without --split, every task of this family: myodm (MyoSuite's 90 track tasks) or adroit (TCDM's 43)."""
  json: bool = False
  """Print JSON records instead of a table."""
  frames: bool = True
  """Read each reference file for its number of frames (needs the asset cache)."""
  cache_dir: str | None = None


def tasks_main(args: TasksArgs) -> None:
  from myodex_warp.sim.scene import reference_frames
  from myodex_warp.tasks import registry

  tasks = registry.split(args.split) if args.split else registry.all_tasks(args.family)
  records = []
  for t in tasks:
    record = {"id": t.id, "name": t.name, "object": t.object, "reference": t.reference, "splits": list(registry.splits_of(t))}
    if args.frames:
      record["frames"] = reference_frames(t, args.cache_dir)
    if t.note:
      record["note"] = t.note
    records.append(record)
  if args.json:
    print(json.dumps(records, indent=1))
    return
  for r in records:
    frames = f"{r['frames']:>4}" if "frames" in r else ""
    print(f"{r['name']:<24} {r['id']:<34} {r['object']:<15} {frames}  {','.join(r['splits'])}")


@dataclass
class InfoArgs:
  """Dimensions of a task's compiled model."""

  task: Annotated[str, tyro.conf.Positional]
  json: bool = False
  cache_dir: str | None = None


def info_main(args: InfoArgs) -> None:
  from myodex_warp.sim.scene import load_task, model_info

  info = model_info(load_task(args.task, args.cache_dir))
  if args.json:
    print(json.dumps(info, indent=1))
  else:
    for key, value in info.items():
      print(f"{key:<18} {value}")


def eval_main(args: EvalArgs) -> list[CheckpointEval]:
  """`myodex eval`: evaluates checkpoints per noise level and, for several levels, plots success against noise.

  The command joins the two because evaluation (training layer) writes the documents that the noise plot
  (analysis layer, above it) reads.
  """
  from myodex_warp.analysis.noise import plot_noise_sweep
  from myodex_warp.training.eval_format import summary
  from myodex_warp.training.evaluate import evaluate_checkpoints

  results = evaluate_checkpoints(
    args.checkpoint, args.tasks, args.episodes, args.noise_mm, args.device, args.kind, args.label, args.json, args.targets, args.nthread
  )
  for result in results:
    for doc in result.docs.values():
      print(summary(doc))
    print(f"eval documents in {result.directory}")
    if len(result.docs) > 1:
      plot_noise_sweep({next(iter(result.docs.values()))["label"]: list(result.docs.values())}, result.directory / "noise.png")
  return results


# Each command's module is imported only when it runs, so `myodex tasks` starts without torch or warp. An entry
# is (module, its arguments' dataclass, the function run on them); a function of another module is `module:name`.
COMMANDS: dict[str, tuple[str, str, str]] = {
  "assets": (__name__, "AssetsArgs", "assets_main"),
  "tasks": (__name__, "TasksArgs", "tasks_main"),
  "info": (__name__, "InfoArgs", "info_main"),
  "rollout": ("myodex_warp.training.rollout", "RolloutArgs", "main"),
  "export-usd": ("myodex_warp.export.usd_cli", "ExportUsdArgs", "main"),
  "render": ("myodex_warp.export.video", "RenderArgs", "main"),
  "eval": ("myodex_warp.training.evaluate", "EvalArgs", f"{__name__}:eval_main"),
  "synergy": ("myodex_warp.analysis.synergy", "SynergyArgs", "main"),
  "noise": ("myodex_warp.analysis.noise", "NoiseArgs", "main"),
  "report": ("myodex_warp.analysis.report", "ReportArgs", "main"),
  "study": ("myodex_warp.analysis.study", "StudyArgs", "main"),
  "bench": ("myodex_warp.bench.run", "BenchArgs", "main"),
  "parity": ("myodex_warp.bench.parity", "ParityArgs", "main"),
  "profile-train": ("myodex_warp.bench.train_profile", "TrainProfileArgs", "main"),
  "bench-learners": ("myodex_warp.bench.learners", "BenchLearnersArgs", "main"),
  "buffers": ("myodex_warp.bench.reference_buffers", "BuffersArgs", "main"),
  "run-stats": ("myodex_warp.bench.run_stats", "RunStatsArgs", "main"),
  "peer-check": ("myodex_warp.bench.peer_check", "PeerCheckArgs", "main"),
  "compile-kernels": ("myodex_warp.training.kernels", "CompileKernelsArgs", "main"),
}


def _command(name: str) -> tuple[type, Callable]:
  if name not in COMMANDS:
    raise MyoDexError(f"unknown command {name!r}; accepted: {', '.join(COMMANDS)}")
  module, args_type, run = COMMANDS[name]
  loaded = importlib.import_module(module)
  run_module, _, run = run.rpartition(":")
  return getattr(loaded, args_type), getattr(importlib.import_module(run_module) if run_module else loaded, run)


def main(argv: list[str] | None = None) -> int:
  argv = list(sys.argv[1:] if argv is None else argv)
  try:
    if not argv or argv[0] in ("-h", "--help"):
      print(__doc__)
      return 0
    args_type, run = _command(argv[0])
    run(tyro.cli(args_type, args=argv[1:], prog=f"myodex {argv[0]}"))
  except MyoDexError as e:
    print(f"myodex: error: {e}", file=sys.stderr)
    return 2
  return 0


if __name__ == "__main__":
  sys.exit(main())
