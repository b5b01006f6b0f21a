"""The arithmetic of the PPO update (`ppo.update_precision`), set around rsl-rl's `update` call."""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager

import torch


@contextmanager
def update_precision(alg, precision: str) -> Iterator[None]:
  """Runs the block's PPO updates of `alg` in `precision` (`ppo.update_precision`), restoring torch's settings after.

  TensorFloat-32 is a process-wide torch switch; it is set for the update alone, as the environment's torch
  terms (quaternions, rotation errors) need full float32.
  """
  tf32, mixed = torch.backends.cuda.matmul.allow_tf32, alg.use_mixed_precision
  torch.backends.cuda.matmul.allow_tf32 = precision == "tf32"
  alg.use_mixed_precision = precision == "bf16"
  try:
    yield
  finally:
    torch.backends.cuda.matmul.allow_tf32, alg.use_mixed_precision = tf32, mixed
