"""Tiny training runs (CPU, MuJoCo C backend) shared by the tests that need a trained checkpoint."""

from __future__ import annotations

import importlib.util
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
TASKS = ("cup-drink1", "airplane-fly1")
NUM_ENVS = 8
STEPS = 8
SAMPLES = NUM_ENVS * STEPS


def tiny_args(
  log_root: Path,
  run_name: str,
  tasks: tuple[str, ...] = TASKS,
  iterations: int = 2,
  num_envs: int = NUM_ENVS,
  save_interval: int | None = None,
) -> list[str]:
  """Flags of a tiny training run; `save_interval` 1 checkpoints every iteration."""
  args = [
    "--device", "cpu",
    "--env.tasks", *tasks,
    "--env.num-envs", str(num_envs),
    "--runner.num-steps-per-env", str(STEPS),
    "--runner.max-samples", "0",
    "--runner.max-iterations", str(iterations),
    "--runner.log-root", str(log_root),
    "--runner.run-name", run_name,
  ]  # fmt: skip
  return args + (["--runner.save-interval", str(save_interval)] if save_interval else [])


def script(name: str):
  """Imports `train/<name>.py` as a module, to call its entry function in this process."""
  spec = importlib.util.spec_from_file_location(f"train_{name}", ROOT / "train" / f"{name}.py")
  module = importlib.util.module_from_spec(spec)
  spec.loader.exec_module(module)
  return module
