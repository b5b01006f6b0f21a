"""Reward terms: pure functions of a StepContext, each (nworld,). Weights live only in `RewardCfg`.

With the default weights the sum is MyoSuite 2.12.2's TrackEnv reward:

  exp(-50 (‖Δp‖ + 0.1 θ/π)) + exp(-40 ‖p_obj − p_lunate‖) + 1·lifted − 2·terminated

and with TCDM's (`tcdm_weights`, the Adroit tasks') TCDM's `ObjectMimic` reward:

  10·exp(-50 (‖Δp‖ + 0.1 φ/π)) + 2.5·lifted

where θ is MyoSuite's rotation distance (0 to 2π) and φ the shortest angle between object and target (0 to π),
as TCDM's quaternion library measures it. Penalties return positive values and carry negative weights.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field

import torch

from myodex_warp.mdp import math as mdp_math
from myodex_warp.mdp.context import StepContext, hand_points, hand_reference


def object_tracking(ctx: StepContext, pos_scale: float = 50.0, rot_weight: float = 0.1) -> torch.Tensor:
  """exp(-pos_scale (‖Δp‖ + rot_weight θ/π)): the object follows its reference pose."""
  return torch.exp(-pos_scale * (ctx.pos_err + rot_weight * ctx.rot_err / math.pi))


def object_position_tracking(ctx: StepContext, pos_scale: float = 50.0) -> torch.Tensor:
  """exp(-pos_scale ‖Δp‖): `object_tracking` without its rotation part, the position alone that success measures.

  An object held turned away from its target pose (1.7 rad, the hammer of docs/training.md) adds 0.054 to
  `object_tracking`'s exponent, as much as 5.4 cm of position error, and flattens it at every position; this
  term keeps the slope of 50 exp(-50 d) per metre whatever the rotation. Weight 0 in MyoSuite."""
  return torch.exp(-pos_scale * ctx.pos_err)


def object_approach(ctx: StepContext, pos_scale: float = 5.0) -> torch.Tensor:
  """exp(-pos_scale ‖Δp‖): a wide kernel that still rises as the object comes towards its target from tens of
  centimetres away, where `object_tracking`'s exp(-50 ·) is flat (0.007 at 10 cm). Weight 0 in MyoSuite."""
  return object_position_tracking(ctx, pos_scale)


def object_precision(ctx: StepContext, pos_scale: float = 200.0) -> torch.Tensor:
  """exp(-pos_scale ‖Δp‖): a narrow kernel for the last centimetre that success counts (‖Δp‖ < 1 cm), where
  `object_position_tracking`'s exp(-50 ·) changes by 0.14 from 1.5 to 0.5 cm and this one by 0.32 (0.05 to 0.37).
  Weight 0 in MyoSuite."""
  return object_position_tracking(ctx, pos_scale)


def object_mimic(ctx: StepContext, pos_scale: float = 50.0, rot_weight: float = 0.1) -> torch.Tensor:
  """exp(-pos_scale (‖Δp‖ + rot_weight φ/π)), φ the shortest angle between object and target: TCDM's
  `ObjectMimic` term."""
  angle = mdp_math.shortest_angle(ctx.rot_diff)
  return torch.exp(-pos_scale * (ctx.pos_err + rot_weight * angle / math.pi))


def hand_object_proximity(ctx: StepContext, scale: float = 40.0) -> torch.Tensor:
  """exp(-scale ‖p_obj − p_lunate‖): the hand stays at the object (MyoSuite's pre-grasp term)."""
  return torch.exp(-scale * ctx.hand_obj_dist)


def fingertips_to_object(ctx: StepContext, scale: float = 20.0) -> torch.Tensor:
  """exp(-scale × the mean over the robot's hand points of ‖p − p_obj‖): the fingers close on the object.

  A grasp has to be found before the object can follow its target, and random muscle actions from the
  pre-grasp lift no object (docs/training.md, "What exploration finds"); this term rises as the fingers
  close around the object's COM, before any lift. The MyoHand's points are its five distal phalanges, the
  Adroit's TCDM's 16 hand points (the wrist and three on each finger; `sim/robots.py`). Weight 0 in MyoSuite."""
  return torch.exp(-scale * fingertip_distance(ctx))


def fingertip_distance(ctx: StepContext) -> torch.Tensor:
  """(nworld,) the mean over the robot's hand points of ‖p − p_obj‖ (m): `fingertips_to_object`'s d."""
  points = hand_points(ctx, "the fingertips_to_object reward", "give it weight 0")
  return torch.linalg.vector_norm(points - ctx.obj_pos[:, None], dim=-1).mean(-1)


def lift_bonus(ctx: StepContext) -> torch.Tensor:
  """1 when the target and the object are both at least 2 cm above the object's resting height."""
  return ((ctx.target_pos[:, 2] >= ctx.lift_z) & (ctx.obj_pos[:, 2] >= ctx.lift_z)).float()


def hand_pose_tracking(ctx: StepContext, scale: float = 5.0) -> torch.Tensor:
  """exp(-scale ‖qpos[:29] − reference‖²): the hand follows the reference posture (weight 0 in MyoSuite)."""
  return torch.exp(-scale * (ctx.qpos[:, hand_reference(ctx)] - ctx.target_robot).square().sum(-1))


def muscle_effort(ctx: StepContext) -> torch.Tensor:
  """‖act‖₂: the paper's muscle-effort penalty (eq. 1, λ3 unpublished)."""
  return torch.linalg.vector_norm(ctx.act, dim=-1)


def termination(ctx: StepContext, terminated: torch.Tensor) -> torch.Tensor:
  """1 where the episode terminated this step (object lost)."""
  return terminated.float()


TERMS: dict[str, Callable[..., torch.Tensor]] = {
  "object_tracking": object_tracking,
  "object_position_tracking": object_position_tracking,
  "object_approach": object_approach,
  "object_precision": object_precision,
  "object_mimic": object_mimic,
  "hand_object_proximity": hand_object_proximity,
  "fingertips_to_object": fingertips_to_object,
  "lift_bonus": lift_bonus,
  "hand_pose_tracking": hand_pose_tracking,
  "muscle_effort": muscle_effort,
  "termination": termination,
}


def _myosuite_weights() -> dict[str, float]:
  return {
    "object_tracking": 1.0,
    "object_position_tracking": 0.0,
    "object_approach": 0.0,
    "object_precision": 0.0,
    "hand_object_proximity": 1.0,
    "fingertips_to_object": 0.0,
    "lift_bonus": 1.0,
    "hand_pose_tracking": 0.0,
    "muscle_effort": 0.0,
    "termination": -2.0,
  }


def tcdm_weights() -> dict[str, float]:
  """TCDM's ObjectMimic reward (its `pgdm.yaml`: object_reward_scale 10, lift_bonus_mag 2.5)."""
  return {"object_mimic": 10.0, "lift_bonus": 2.5}


@dataclass
class RewardCfg:
  """Weights of the reward terms; a term of weight 0 is not computed."""

  weights: dict[str, float] = field(default_factory=_myosuite_weights)


def compute_rewards(cfg: RewardCfg, ctx: StepContext, terminated: torch.Tensor) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
  """The weighted sum (nworld,) and each weighted term (nworld,) by name."""
  unknown = set(cfg.weights) - set(TERMS)
  if unknown:
    raise KeyError(f"unknown reward terms {sorted(unknown)}; accepted: {sorted(TERMS)}")
  terms = {}
  for name, weight in cfg.weights.items():
    if weight == 0.0:
      continue
    value = TERMS[name](ctx, terminated) if name == "termination" else TERMS[name](ctx)
    terms[name] = weight * value
  total = torch.stack(list(terms.values())).sum(0) if terms else torch.zeros_like(ctx.pos_err)
  return total, terms
