"""A tiny run and its resume trained by the processes of `torchrun --standalone --nproc-per-node 2 tests/two_processes.py OUT`.

Every process trains through `train/multitask.py`'s own config and `runner.train` on the MuJoCo C backend, gloo
between the processes, and after each update writes what it holds to `OUT/dumps/rank<r>_it<i>.pt`: rsl-rl's
checkpoint dict of its actor, critic and optimizer (normalisers included), its learning rate, and the episodes
that ended and the mean reward in its own storage, which tests/test_torchrun.py compares across the processes
and against the run directory `OUT/runs/two` that process 0 wrote.
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

import torch
from tiny_runs import tiny_args

from myodex_warp import distributed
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
    own = {"episodes": int(alg.storage.dones.sum()), "step_reward": float(alg.storage.rewards.mean()), "learning_rate": alg.learning_rate}
    torch.save({**alg.save(), **own}, dumps / f"rank{rank}_it{progress.iteration}.pt")

  # Both runs in the same processes, whose process group the first one starts and the second one reuses.
  result = train(parse_cli(("pretrain14",), "prior", args(out, 2)), on_update=dump)
  train(parse_cli(("pretrain14",), "prior", args(out, 3) + ["--resume", str(result.run_dir)]), on_update=dump)
  distributed.stop()


if __name__ == "__main__":
  main(Path(sys.argv[1]))
