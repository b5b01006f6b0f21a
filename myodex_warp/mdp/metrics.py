"""Tracking metrics of the paper (§5), accumulated per episode and per task on the device.

For an episode of the full length L (75 control steps):

  success S      fraction of the L steps whose object position error is below 1 cm,
  error E        mean object position error (m) over the steps taken,
  orientation O  mean geodesic angle (rad) between object and target over the steps taken,
  solved         S >= 0.8,
  lifted         whether the object's COM rose at least once 2 cm above where the task's start state (the
                 pre-grasp) puts it, also in an episode that starts at another reference frame
                 (`StepContext.lifted_z`): a policy that lifts the object beside its target scores the S of one
                 that holds it still, and this tells them apart. The lift bonus's height is MyoSuite's, 2 cm above
                 the COM at qpos0, which for some objects lies at or below their pre-grasp height.

A terminated episode counts its missing steps as failures in S, so that losing the object early never scores
better than holding it.

The Adroit tasks' S is TCDM's `obj_success` instead: the share of the trajectory's F − 1 frames after the first
with the COM within 1 cm of the target, where after the episode stops (early, or at L − 1 < F − 1 steps) the
object's last position is held for the frames left, as TCDM's error tracker fills them (`TaskTable.hold_last`).
"""

from __future__ import annotations

from collections.abc import Callable

import torch

from myodex_warp.mdp import math as mdp_math
from myodex_warp.mdp.context import StepContext

SUCCESS_RADIUS = 0.01
SOLVED_SUCCESS = 0.8


class EpisodeMetrics:
  """Running per-world sums and per-task totals of finished episodes; no host synchronisation until `pop`."""

  _FIELDS = ("episodes", "success", "error", "orientation", "solved", "length", "lifted", "nonfinite")
  _MEANS = ("success", "error", "orientation", "solved", "length", "lifted")

  def __init__(self, nworld: int, ntask: int, episode_length: int | torch.Tensor, device: str, hold_last: bool = False):
    """`episode_length`: the frames S is the share of, one number or (nworld,) per world: the episode length L,
    or with `hold_last` (TCDM's `obj_success`, `TaskTable.hold_last`) the trajectory's F − 1."""
    self.success_frames = episode_length
    self.hold_last = hold_last
    # The running sums are rows of one tensor and the totals one tensor so that a step clears and closes
    # them in one operation each.
    self._sums = torch.zeros(5, nworld, device=device)
    self._hits, self._err, self._rot, self._len, self._lifted = self._sums
    self._totals = torch.zeros(len(self._FIELDS), ntask, device=device)
    self._finished = torch.zeros(len(self._FIELDS), nworld, device=device)
    self._held = torch.zeros(nworld, device=device)

  def accumulate(self, ctx: StepContext, valid: torch.Tensor) -> None:
    """Adds this step's errors of the worlds whose state is finite (`valid`, (nworld,) bool)."""
    w = valid.float()
    hit = (ctx.pos_err < SUCCESS_RADIUS).float()
    if self.hold_last:
      # TCDM's tracker keeps its F - 1 frames: the steps of a longer episode after them do not count.
      hit = hit * (ctx.step <= ctx.table.success_frames[ctx.task]).float()
      self._held = held_hits(ctx)
    self._hits += w * hit
    self._err += w * torch.nan_to_num(ctx.pos_err)
    self._rot += w * torch.nan_to_num(mdp_math.geodesic_angle(ctx.obj_quat, ctx.target_quat))
    self._len += 1.0
    torch.maximum(self._lifted, w * (ctx.obj_pos[:, 2] >= ctx.lifted_z).float(), out=self._lifted)

  def finish(self, done: torch.Tensor, task: torch.Tensor, nonfinite: torch.Tensor, counted: torch.Tensor | None = None) -> None:
    """Closes the episodes of `done` worlds into their task's totals and clears their sums; with `counted`
    (nworld,) bool, only those episodes enter the totals."""
    cleared = done.float()
    d = cleared if counted is None else (done & counted).float()
    length = self._len.clamp(min=1.0)
    success = (self._hits + self._held) / self.success_frames
    per_world = torch.stack(
      (
        d,
        d * success,
        d * self._err / length,
        d * self._rot / length,
        d * (success >= SOLVED_SUCCESS).float(),
        d * self._len,
        d * self._lifted,
        nonfinite.float(),
      )
    )
    self._totals.index_add_(1, task, per_world)
    self._sums.mul_(1.0 - cleared)
    self._finished = per_world

  def finished(self) -> dict[str, torch.Tensor]:
    """Each world's success, error, orientation, solved, length and lifted (nworld,) of the episode the last
    `finish` closed; zero in the worlds whose episode goes on."""
    return {k: self._finished[self._FIELDS.index(k)] for k in self._MEANS}

  def discard(self) -> None:
    """Drops the sums of the episodes in progress, which a reset of every world cuts short."""
    self._sums.zero_()

  def pop(
    self, names: tuple[str, ...], reduce: Callable[[torch.Tensor], torch.Tensor] | None = None
  ) -> dict[str, dict[str, float]]:
    """Per-task means of the episodes finished since the last pop (tasks without one are left out).

    `reduce` sums the totals in place over processes that each step worlds of their own (`Processes.sum`), so
    that the means cover all of their episodes.
    """
    totals = self._totals.clone()
    self._totals.zero_()
    if reduce is not None:
      reduce(totals)
    totals = dict(zip(self._FIELDS, totals.cpu()))
    out = {}
    for i, name in enumerate(names):
      n = float(totals["episodes"][i])
      if n == 0 and totals["nonfinite"][i] == 0:
        continue
      row = {k: float(totals[k][i]) / max(n, 1.0) for k in self._MEANS}
      row["episodes"] = n
      row["nonfinite"] = float(totals["nonfinite"][i])
      out[name] = row
    return out


def held_hits(ctx: StepContext) -> torch.Tensor:
  """(nworld,) the frames after this step, up to the task's `success_frames`, whose target the object's position
  now is within SUCCESS_RADIUS of: what TCDM's tracker counts when the episode stops here and it holds the last
  position for the frames left."""
  table = ctx.table
  frames = mdp_math.constant(tuple(range(table.object.shape[1])), ctx.step.device, torch.long)
  later = (frames > ctx.step[:, None]) & (frames <= table.success_frames[ctx.task][:, None])
  near = torch.linalg.vector_norm(table.object[ctx.task, :, :3] - ctx.obj_pos[:, None], dim=-1) < SUCCESS_RADIUS
  return (near & later).sum(-1).float()
