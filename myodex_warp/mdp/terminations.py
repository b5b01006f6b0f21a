"""Termination terms (SPEC §3): the episode ends when the object leaves its reference or the hand."""

from __future__ import annotations

from dataclasses import dataclass

import torch

from myodex_warp.mdp.context import StepContext


@dataclass
class TerminationCfg:
  object_fail: float = 0.25
  """Terminate when ‖object COM − target‖ reaches this (m)."""
  hand_fail: float = 0.25
  """Terminate when ‖object COM − lunate COM‖ reaches this (m)."""


def object_lost(cfg: TerminationCfg, ctx: StepContext) -> torch.Tensor:
  """(nworld,) bool: MyoSuite's `check_termination` with its object and wrist tests."""
  return (ctx.pos_err >= cfg.object_fail) | (ctx.hand_obj_dist >= cfg.hand_fail)
