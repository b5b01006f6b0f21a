"""A tiny run and its resume trained by the processes of `torchrun --standalone --nproc-per-node 2 tests/two_processes.py OUT`.

Every process trains through `train/multitask.py`'s own config and `runner.train` on the MuJoCo C backend, gloo
between the processes, and after each update writes what it holds to `OUT/dumps/rank<r>_it<i>.pt`: rsl-rl's
checkpoint dict of its actor, critic and optimizer (normalisers included), its learning rate, the episodes that
ended and the mean reward in its own storage, and the task metrics its environment adapter reported.
tests/test_torchrun.py compares them across the processes and against the run directory `OUT/runs/two` that
process 0 wrote. A third call, a fresh run of the same name, must fail in both processes: `OUT/refused_rank<r>.txt`
holds each one's error.
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

import torch
from tiny_runs import tiny_args

from myodex_warp import distributed
from myodex_warp.errors import MyoDexError
from myodex_warp.training.config import parse_cli
from myodex_warp.training.runner import Progress, train

NUM_ENVS = 4
"""Worlds of each process."""


def args(out: Path, iterations: int) -> list[str]:
  return tiny_args(out / "runs", "two", tasks=("cup-drink1",), iterations=iterations, num_envs=NUM_ENVS) + ["--env.physics.nthread", "1"]


def main(out: Path) -> None:
  dumps = out / "dumps"
  dumps.mkdir(parents=True, exist_ok=True)
  rank = int(os.environ["RANK"])

  def dump(runner, progress: Progress) -> None:
    alg = runner.alg
    own = {
      "episodes": int(alg.storage.dones.sum()),
      "step_reward": float(alg.storage.rewards.mean()),
      "learning_rate": alg.learning_rate,
      "tasks": runner.env.last_metrics,
    }
    torch.save({**alg.save(), **own}, dumps / f"rank{rank}_it{progress.iteration}.pt")

  # Both runs in the same processes, whose process group the first one starts and the second one reuses.
  result = train(parse_cli(("pretrain14",), "prior", args(out, 2)), on_update=dump)
  train(parse_cli(("pretrain14",), "prior", args(out, 3) + ["--resume", str(result.run_dir)]), on_update=dump)
  # A run that process 0 refuses to start is refused in every process, none left waiting for it.
  try:
    train(parse_cli(("pretrain14",), "prior", args(out, 2)))
  except MyoDexError as error:
    (out / f"refused_rank{rank}.txt").write_text(str(error))
  distributed.stop()


if __name__ == "__main__":
  main(Path(sys.argv[1]))
