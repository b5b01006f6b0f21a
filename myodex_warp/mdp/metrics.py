"""Tracking metrics of the paper (§5), accumulated per episode and per task on the device.

For an episode of the full length L (75 control steps):

  success S      fraction of the L steps whose object position error is below 1 cm,
  error E        mean object position error (m) over the steps taken,
  orientation O  mean geodesic angle (rad) between object and target over the steps taken,
  solved         S >= 0.8.

A terminated episode counts its missing steps as failures in S, so that losing the object early never scores
better than holding it.
"""

from __future__ import annotations

import torch

from myodex_warp.mdp import math as mdp_math
from myodex_warp.mdp.context import StepContext

SUCCESS_RADIUS = 0.01
SOLVED_SUCCESS = 0.8


class EpisodeMetrics:
  """Running per-world sums and per-task totals of finished episodes; no host synchronisation until `pop`."""

  _FIELDS = ("episodes", "success", "error", "orientation", "solved", "length", "nonfinite")

  def __init__(self, nworld: int, ntask: int, episode_length: int, device: str):
    self.episode_length = episode_length
    self._hits = torch.zeros(nworld, device=device)
    self._err = torch.zeros(nworld, device=device)
    self._rot = torch.zeros(nworld, device=device)
    self._len = torch.zeros(nworld, device=device)
    self._totals = {f: torch.zeros(ntask, device=device) for f in self._FIELDS}

  def accumulate(self, ctx: StepContext, valid: torch.Tensor) -> None:
    """Adds this step's errors of the worlds whose state is finite (`valid`, (nworld,) bool)."""
    w = valid.float()
    self._hits += w * (ctx.pos_err < SUCCESS_RADIUS).float()
    self._err += w * torch.nan_to_num(ctx.pos_err)
    self._rot += w * torch.nan_to_num(mdp_math.geodesic_angle(ctx.obj_quat, ctx.target_quat))
    self._len += 1.0

  def finish(self, done: torch.Tensor, task: torch.Tensor, nonfinite: torch.Tensor) -> None:
    """Closes the episodes of `done` worlds into their task's totals and clears their sums."""
    d = done.float()
    length = self._len.clamp(min=1.0)
    success = self._hits / self.episode_length
    per_world = {
      "episodes": d,
      "success": d * success,
      "error": d * self._err / length,
      "orientation": d * self._rot / length,
      "solved": d * (success >= SOLVED_SUCCESS).float(),
      "length": d * self._len,
      "nonfinite": nonfinite.float(),
    }
    for name, value in per_world.items():
      self._totals[name].index_add_(0, task, value)
    keep = 1.0 - d
    for buf in (self._hits, self._err, self._rot, self._len):
      buf.mul_(keep)

  def discard(self) -> None:
    """Drops the sums of the episodes in progress, which a reset of every world cuts short."""
    for buf in (self._hits, self._err, self._rot, self._len):
      buf.zero_()

  def pop(self, names: tuple[str, ...]) -> dict[str, dict[str, float]]:
    """Per-task means of the episodes finished since the last pop (tasks without one are left out)."""
    totals = {k: v.to("cpu", copy=True) for k, v in self._totals.items()}
    for v in self._totals.values():
      v.zero_()
    out = {}
    for i, name in enumerate(names):
      n = float(totals["episodes"][i])
      if n == 0 and totals["nonfinite"][i] == 0:
        continue
      row = {k: float(totals[k][i]) / max(n, 1.0) for k in ("success", "error", "orientation", "solved", "length")}
      row["episodes"] = n
      row["nonfinite"] = float(totals["nonfinite"][i])
      out[name] = row
    return out
