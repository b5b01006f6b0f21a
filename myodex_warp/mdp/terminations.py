"""Termination terms (SPEC §3): the episode ends when the object leaves its reference or the hand.

TCDM's tasks end on the first test alone (`ObjectMimic.check_termination`: ‖COM − target‖² ≥ 0.25²), which a
`hand_fail` of 0 gives.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from myodex_warp.mdp.context import StepContext


@dataclass
class TerminationCfg:
  object_fail: float = 0.25
  """Terminate when ‖object COM − target‖ reaches this (m)."""
  hand_fail: float = 0.25
  """Terminate when ‖object COM − palm COM‖ reaches this (m; MyoHand's lunate); 0 or less: no hand test."""


def object_lost(cfg: TerminationCfg, ctx: StepContext) -> torch.Tensor:
  """(nworld,) bool: MyoSuite's `check_termination` with its object and wrist tests (TCDM's without the wrist's)."""
  lost = ctx.pos_err >= cfg.object_fail
  return lost | (ctx.hand_obj_dist >= cfg.hand_fail) if cfg.hand_fail > 0 else lost
