"""Observation terms: pure functions of a StepContext, each (nworld, dim), concatenated in config order.

MyoSuite's 142-dimensional observation is `qpos, qvel, hand_qpos_err, placeholder, obj_com_err, act`. The paper's
state adds the object pose and velocity and a positional encoding of time; the default adds those, target poses
a few frames ahead, and a one-hot task code over a fixed vocabulary (SPEC §3).

The Adroit tasks observe TCDM's state in part and the project's target and time features (ADROIT_TERMS,
docs/adroit.md): qpos and qvel, the positions of TCDM's 16 hand points, the object's error to its target, the
targets ahead, the time encoding of the 25 Hz clock and the task code over `adroit43`.

The task code's vocabulary is every MyoDM task (`all90`), not the tasks of the run, so a prior trained on
`pretrain14` takes a held-out task unchanged: the held-out task's slot is one the prior never saw set, its
first-layer weights are still their initial values, and fine-tuning trains them.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field

import torch

from myodex_warp.mdp import math as mdp_math
from myodex_warp.mdp.context import StepContext, hand_reference, object_hinges, object_slides
from myodex_warp.mdp.context import hand_points as context_hand_points


@dataclass
class ObservationCfg:
  """Which terms make the actor's and the critic's observations, and their parameters."""

  policy: tuple[str, ...] = (
    "qpos",
    "qvel",
    "hand_qpos_err",
    "placeholder",
    "obj_com_err",
    "act",
    "obj_rot_err",
    "obj_velocity",
    "target_lookahead",
    "time_encoding",
    "task_onehot",
  )
  critic_extra: tuple[str, ...] = ()
  """Terms only the critic sees, appended to the policy terms (e.g. `hand_obj_offset`, `lift_state`)."""
  lookahead: tuple[int, ...] = (1, 5, 10)
  """Reference frames ahead of the current one whose object pose `target_lookahead` shows."""
  time_periods: tuple[float, ...] = (0.25, 0.5, 1.0, 2.0)
  """Periods (s) of the sin/cos encoding of the reference clock."""
  noise_mm: float = 0.0
  """Standard deviation (mm) of Gaussian noise on the observed object position (the paper's noise study)."""
  vocabulary: str = "all90"
  """The split whose tasks index `task_onehot`."""


@dataclass
class ObsInput:
  """A StepContext plus what only observations need: the noisy object position and the configuration."""

  ctx: StepContext
  obj_pos: torch.Tensor
  """(nworld, 3) the observed object COM (with noise when configured)."""
  cfg: ObservationCfg = field(default_factory=ObservationCfg)
  vocab_size: int = 1


def qpos(o: ObsInput) -> torch.Tensor:
  """(nworld, nq) joint positions, the object slides shifted by the observation noise."""
  # Without noise the shift is zero; the concatenation of the terms copies the context's qpos anyway.
  if o.obj_pos is o.ctx.obj_pos:
    return o.ctx.qpos
  q = o.ctx.qpos.clone()
  q[:, object_slides(o.ctx)] += o.obj_pos - o.ctx.obj_pos
  return q


def qvel(o: ObsInput) -> torch.Tensor:
  return o.ctx.qvel


def hand_qpos_err(o: ObsInput) -> torch.Tensor:
  """(nworld, nref) qpos[:nref] minus the reference posture (MyoDM: 29; empty without a hand reference)."""
  return o.ctx.qpos[:, hand_reference(o.ctx)] - o.ctx.target_robot


def placeholder(o: ObsInput) -> torch.Tensor:
  """(nworld, 1) zero: MyoSuite's hand velocity error, empty because the references carry no velocity."""
  return torch.zeros_like(o.ctx.pos_err)[:, None]


def obj_com_err(o: ObsInput) -> torch.Tensor:
  """(nworld, 3) object COM minus target position."""
  return o.obj_pos - o.ctx.target_pos


def act(o: ObsInput) -> torch.Tensor:
  return o.ctx.act


def obj_rot_err(o: ObsInput) -> torch.Tensor:
  """(nworld, 4) the rotation from target to object, q_obj ⊗ conj(q_target), sign-fixed to w >= 0."""
  diff = o.ctx.rot_diff
  return torch.where(diff[:, :1] < 0, -diff, diff)


def obj_velocity(o: ObsInput) -> torch.Tensor:
  """(nworld, 6) object linear velocity (its slides) and world angular velocity."""
  hinges = object_hinges(o.ctx)
  omega = mdp_math.hinge_angular_velocity(o.ctx.qpos[:, hinges], o.ctx.qvel[:, hinges])
  return torch.cat((o.ctx.qvel[:, object_slides(o.ctx)], omega), -1)


def target_lookahead(o: ObsInput) -> torch.Tensor:
  """(nworld, 7 k) target object pose k frames ahead: position relative to the object, then quaternion."""
  table, task = o.ctx.table, o.ctx.task
  ahead = mdp_math.constant(o.cfg.lookahead, task.device, torch.long)
  frames = table.frame(task[:, None], o.ctx.step[:, None] + ahead)
  target = table.object[task[:, None], frames]
  return torch.cat((target[..., :3] - o.obj_pos[:, None], target[..., 3:]), -1).flatten(1)


def time_encoding(o: ObsInput) -> torch.Tensor:
  """(nworld, 2 p) sin and cos of 2π t / period for each period: where the motion is in its cycle."""
  t = (o.ctx.step.float() * o.ctx.table.control_dt[o.ctx.task])[:, None]
  phase = 2.0 * math.pi * t / mdp_math.constant(o.cfg.time_periods, t.device)
  return torch.cat((torch.sin(phase), torch.cos(phase)), -1)


def task_onehot(o: ObsInput) -> torch.Tensor:
  """(nworld, vocabulary size) one-hot code of the world's task."""
  index = o.ctx.table.vocab_index[o.ctx.task]
  # A scatter rather than `one_hot`, which on the CPU checks the range of the indices with two reductions read
  # back to Python.
  return torch.zeros((len(index), o.vocab_size), device=index.device).scatter_(1, index[:, None], 1.0)


def hand_points(o: ObsInput) -> torch.Tensor:
  """(nworld, 3 P) world positions of the robot's point bodies (TCDM's wrist and finger points of the Adroit, the
  MyoHand's distal phalanges)."""
  return context_hand_points(o.ctx, "the hand_points observation", "leave it out of env.observations").flatten(1)


def hand_obj_offset(o: ObsInput) -> torch.Tensor:
  """(nworld, 3) object COM minus palm COM (critic term; MyoHand's lunate)."""
  return o.ctx.obj_pos - o.ctx.wrist_pos


def lift_state(o: ObsInput) -> torch.Tensor:
  """(nworld, 2) object and target height above the lift threshold (critic term)."""
  return torch.stack((o.ctx.obj_pos[:, 2] - o.ctx.lift_z, o.ctx.target_pos[:, 2] - o.ctx.lift_z), -1)


TERMS: dict[str, Callable[[ObsInput], torch.Tensor]] = {
  f.__name__: f
  for f in (
    qpos,
    qvel,
    hand_qpos_err,
    placeholder,
    obj_com_err,
    act,
    obj_rot_err,
    obj_velocity,
    target_lookahead,
    time_encoding,
    task_onehot,
    hand_points,
    hand_obj_offset,
    lift_state,
  )
}
MYOSUITE_TERMS = ("qpos", "qvel", "hand_qpos_err", "placeholder", "obj_com_err", "act")
"""The terms of MyoSuite's 142-dimensional observation, in its order."""
ADROIT_TERMS = ("qpos", "qvel", "hand_points", "obj_com_err", "obj_rot_err", "target_lookahead", "time_encoding", "task_onehot")
"""The Adroit tasks' policy observation: TCDM's qpos, qvel and hand points (its state without the points'
orientations and velocities, which qpos and qvel determine), the project's target and time features and the task
code; 205 values on an object task with the `adroit43` vocabulary."""


def compute(terms: tuple[str, ...], o: ObsInput) -> torch.Tensor:
  """Concatenates `terms` into (nworld, dim)."""
  return torch.cat([TERMS[t](o) for t in terms], -1)
