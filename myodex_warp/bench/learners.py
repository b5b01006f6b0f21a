"""`myodex bench-learners`: K single-task learners side by side in one process against K separate runs.

Both train the same K tasks with the same PPO settings and `--worlds` worlds per task for `--iterations`:

  group      one `train_learners` run of K learners over one environment of K × worlds worlds
  separate   K single-task runs of the runner (`myodex_warp.training.runner.train`, rsl-rl's PPO), one after the other

`train_s` is the training loop's time (`wall_time` of metrics.jsonl, summed over the separate runs), `total_s`
the wall-clock including building the environments; `samples_per_s` counts every learner's samples over
`train_s`. It prints a table and writes JSON (`--out`). The runs go to a temporary directory.
"""

from __future__ import annotations

import json
import tempfile
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import torch

from myodex_warp.bench.run import machine_info
from myodex_warp.envs.config import EnvCfg
from myodex_warp.files import atomic_write_text
from myodex_warp.sim.physics import PhysicsCfg
from myodex_warp.training.config import PpoCfg, RunnerCfg, TrainCfg
from myodex_warp.training.learners import LearnersCfg, train_learners
from myodex_warp.training.runner import METRICS, read_jsonl, train


@dataclass
class BenchLearnersArgs:
  """Time K learners in one process against K separate single-task runs."""

  tasks: tuple[str, ...] = ("cup-drink1", "airplane-fly1", "apple-lift", "stamp-stamp1")
  """One learner per task (from scratch)."""
  worlds: int = 16
  """Worlds per learner."""
  steps: int = 8
  iterations: int = 3
  device: str = "cpu"
  backend: str = "auto"
  """Physics backend (`auto`: MuJoCo C on the CPU, MuJoCo Warp on CUDA)."""
  ppo: PpoCfg = field(default_factory=lambda: PpoCfg(learning_rate=1e-3, schedule="adaptive", num_mini_batches=4))
  out: str = "learners_bench.json"
  threads: int | None = None
  """torch's CPU threads (None: torch's default)."""


def _train_cfg(args: BenchLearnersArgs, log_root: str, run_name: str, tasks: tuple[str, ...]) -> dict:
  return dict(
    env=EnvCfg(tasks=tasks, num_envs=args.worlds, device=args.device, physics=PhysicsCfg(backend=args.backend)),
    ppo=args.ppo,
    runner=RunnerCfg(num_steps_per_env=args.steps, max_iterations=args.iterations, save_interval=args.iterations, log_root=log_root, run_name=run_name),
    device=args.device,
  )


def _row(mode: str, args: BenchLearnersArgs, runs: int, train_s: float, total_s: float) -> dict:
  samples = len(args.tasks) * args.worlds * args.steps * args.iterations
  return {
    "mode": mode, "runs": runs, "learners": len(args.tasks), "worlds": len(args.tasks) * args.worlds, "samples": samples,
    "train_s": round(train_s, 2), "total_s": round(total_s, 2), "samples_per_s": round(samples / train_s, 1),
  }  # fmt: skip


def run(args: BenchLearnersArgs) -> dict:
  if args.threads is not None:
    torch.set_num_threads(args.threads)
  rows = []
  with tempfile.TemporaryDirectory() as root:
    start = time.perf_counter()
    group = train_learners(LearnersCfg(**_train_cfg(args, root, "group", ()), learners=args.tasks))
    total = time.perf_counter() - start
    rows.append(_row("group", args, 1, group.progress.wall_time, total))
    start, train_s = time.perf_counter(), 0.0
    for task in args.tasks:
      result = train(TrainCfg(**_train_cfg(args, root, f"separate_{task}", (task,)), kind="expert"))
      train_s += read_jsonl(result.run_dir / METRICS)[-1]["wall_time"]
    rows.append(_row("separate", args, len(args.tasks), train_s, time.perf_counter() - start))
  rows[0]["speedup"] = round(rows[0]["samples_per_s"] / rows[1]["samples_per_s"], 2)
  return {"machine": machine_info(args.device), "args": asdict(args), "rows": rows}


def main(args: BenchLearnersArgs) -> dict:
  result = run(args)
  print(f"{'mode':<10} {'runs':>4} {'learners':>8} {'worlds':>6} {'samples':>8} {'train_s':>8} {'total_s':>8} {'samples/s':>10}")
  for r in result["rows"]:
    print(f"{r['mode']:<10} {r['runs']:>4} {r['learners']:>8} {r['worlds']:>6} {r['samples']:>8} {r['train_s']:>8.1f} {r['total_s']:>8.1f} {r['samples_per_s']:>10.1f}")
  print(f"speed-up of the group: {result['rows'][0]['speedup']}x")
  atomic_write_text(Path(args.out), json.dumps(result, indent=2))
  return result
