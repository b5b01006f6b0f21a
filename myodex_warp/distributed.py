"""Several training processes (torchrun): which process this one is, and the collectives training needs.

`torchrun --nproc-per-node N train/multitask.py ...` starts N processes and tells each its place through the
environment variables `WORLD_SIZE`, `RANK` and `LOCAL_RANK`; a process without them is the only one, and every
collective here then returns its input. Each process simulates `env.num_envs` worlds of its own on its device,
`cuda:{LOCAL_RANK}` on CUDA and `cpu` on the CPU, and one policy learns from all of them: rsl-rl's PPO averages
the gradients and syncs the observation normalisers over the processes (torch.distributed).

The process group holds gloo for CPU tensors and, where CUDA is available, NCCL for CUDA tensors
(`cpu:gloo,cuda:nccl`), so a collective goes through the backend of its tensor's device and the run's device
need not be known when the group starts: process 0 reads a resumed run's config, device included, and shares it.
"""

from __future__ import annotations

import os
from dataclasses import dataclass

import torch
import torch.distributed as dist

from myodex_warp.errors import MyoDexError


@dataclass(frozen=True)
class Processes:
  """This process's place among the processes that train one policy."""

  world_size: int = 1
  rank: int = 0
  """Global rank; process 0 writes the run directory."""
  local_rank: int = 0
  """Rank on this host, which picks the GPU."""

  @classmethod
  def from_env(cls) -> Processes:
    """The place torchrun gave this process (`WORLD_SIZE`, `RANK`, `LOCAL_RANK`); the only one without them."""
    try:
      world_size, rank, local_rank = (int(os.environ.get(name, default)) for name, default in (("WORLD_SIZE", 1), ("RANK", 0), ("LOCAL_RANK", 0)))
    except ValueError:
      raise MyoDexError(
        f"WORLD_SIZE {os.environ.get('WORLD_SIZE')!r}, RANK {os.environ.get('RANK')!r} and LOCAL_RANK "
        f"{os.environ.get('LOCAL_RANK')!r} must be integers; start several processes with torchrun"
      ) from None
    if world_size < 1 or not (0 <= rank < world_size) or not (0 <= local_rank < world_size):
      raise MyoDexError(f"RANK {rank} and LOCAL_RANK {local_rank} must lie in [0, WORLD_SIZE {world_size})")
    return cls(world_size, rank, local_rank)

  @property
  def several(self) -> bool:
    return self.world_size > 1

  @property
  def main(self) -> bool:
    """Whether this process writes the run directory and prints progress."""
    return self.rank == 0

  def device(self, device: str) -> str:
    """This process's device for a run on `device`: `cuda:{local_rank}` for `cuda`, `cpu` for `cpu`.

    Among several processes a run names the kind of device only, so that every process accepts or refuses it
    alike, before they meet.
    """
    if not self.several or torch.device(device).type != "cuda":
      return device
    if device != "cuda":
      raise MyoDexError(f"device {device!r} under torchrun: give --device cuda, and each process takes cuda:LOCAL_RANK")
    return f"cuda:{self.local_rank}"

  def start(self) -> None:
    """Joins the process group (once per process; nothing for the only process)."""
    if not self.several or dist.is_initialized():
      return
    backend = "gloo"
    if torch.cuda.is_available() and dist.is_nccl_available():
      # NVLink SHARP (multicast) reserves GPU memory on every rank and fails to set up where the fabric lacks it;
      # the all-reduces of a policy's gradients, a few hundred kB, gain nothing from it.
      os.environ.setdefault("NCCL_NVLS_ENABLE", "0")
      backend = "cpu:gloo,cuda:nccl"
    dist.init_process_group(backend=backend, rank=self.rank, world_size=self.world_size)

  def sum(self, tensor: torch.Tensor) -> torch.Tensor:
    """Sums `tensor` over the processes, in place; returns it."""
    if self.several:
      dist.all_reduce(tensor, op=dist.ReduceOp.SUM)
    return tensor

  def max(self, tensor: torch.Tensor) -> torch.Tensor:
    """The elementwise maximum of `tensor` over the processes, in place; returns it."""
    if self.several:
      dist.all_reduce(tensor, op=dist.ReduceOp.MAX)
    return tensor

  def share(self, obj: object) -> object:
    """Process 0's `obj` (any picklable value), in every process."""
    if not self.several:
      return obj
    box = [obj]
    dist.broadcast_object_list(box, src=0)
    return box[0]


def stop() -> None:
  """Leaves the process group, if this process joined one; the training scripts call it at their end."""
  if dist.is_initialized():
    dist.destroy_process_group()
