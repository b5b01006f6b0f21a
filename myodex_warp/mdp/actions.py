"""Action terms: the (nworld, 45) actions in [-1, 1] to the (nworld, nu) controls of one control step.

MyoSuite's mapping (`arm="absolute"`, BaseV0.step): the 39 muscles get 1/(1 + exp(-5 (a − 0.5))) and the arm
mount's 6 position actuators the raw value, which MuJoCo clamps to their ctrlrange, so an action of 0 holds the
arm at the origin of its slides and hinges, 0.1-0.6 m and rad from where most references start.

`arm="residual"` sets the arm's position targets to the reference's arm pose at the end of the control step plus
`arm_scale` times the action: a policy of zero action pulls the arm along the reference's, and its muscles map as
MyoSuite's. Until the reference reaches the pre-grasp's own frame (5-20 frames in: its first frames are the hand's
approach from beyond the hand test, `TaskTable.arm_frame`) the targets stay at the pre-grasp's arm pose. On
MyoSuite's mount the arm follows its targets slowly either way: its slides carry 81.9 kg (77.2 kg of it the hidden
skin mesh of MyoSuite's model) on springs of 175 N/m, and ARTz's 175 N/m cannot lift that weight (803 N) off its
lower limit (`sim/mount.py` offers a lighter and stiffer one). Evaluation uses the mapping the checkpoint was
trained with.

The Adroit's 30 position servos take TCDM's mapping instead (`ctrlrange`): ctrl = mid + a × half of each
actuator's ctrlrange. Which mapping a robot takes is its description's (`sim/robots.py`, `control_mapping`).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import mujoco
import numpy as np
import torch

from myodex_warp.errors import unknown_value

ARM_MODES = ("absolute", "residual")


@dataclass
class ActionCfg:
  """How actions become controls."""

  arm: str = "absolute"
  """`absolute` (MyoSuite's: the action is the arm's position target) or `residual` (the reference's arm pose,
  from the pre-grasp's frame on, plus `arm_scale` × action)."""
  arm_scale: float = 0.5
  """With `residual`, the largest offset from the reference's arm pose, in m for the slides and rad for the
  hinges."""


def check(cfg: ActionCfg) -> None:
  if cfg.arm not in ARM_MODES:
    raise unknown_value("arm action mode", cfg.arm, ARM_MODES)


def muscle_actuators(model: mujoco.MjModel) -> np.ndarray:
  """(nu,) bool: the actuators with muscle activation dynamics, which get MyoSuite's sigmoid of the action."""
  return model.actuator_dyntype == mujoco.mjtDyn.mjDYN_MUSCLE


def actions_to_ctrl(actions: torch.Tensor, muscle: torch.Tensor) -> torch.Tensor:
  """(..., 45) actions in [-1, 1] to MyoSuite's controls: a sigmoid for the muscles (`muscle` (45,) bool), the
  raw value for the arm actuators, which MuJoCo clamps to their ctrlrange."""
  a = actions.clamp(-1.0, 1.0)
  return torch.where(muscle, torch.sigmoid(5.0 * (a - 0.5)), a)


def residual_arm(ctrl: torch.Tensor, actions: torch.Tensor, arm_reference: torch.Tensor, scale: float) -> torch.Tensor:
  """Controls (nworld, nu) whose first arm_reference.shape[-1] entries, the arm's position targets, are
  arm_reference (nworld, narm) + scale × the clamped actions."""
  narm = arm_reference.shape[-1]
  arm = arm_reference + scale * actions[:, :narm].clamp(-1.0, 1.0)
  return torch.cat((arm.to(ctrl.dtype), ctrl[:, narm:]), -1)


def ctrlrange_to_ctrl(actions: torch.Tensor, mid: torch.Tensor, half: torch.Tensor) -> torch.Tensor:
  """(..., nu) actions in [-1, 1] to TCDM's controls: clip(a, -1, 1) × half + mid of each actuator's ctrlrange
  (mid and half (nu,))."""
  return actions.clamp(-1.0, 1.0) * half + mid


def control_mapping(control: str, model: mujoco.MjModel, device: str | torch.device) -> Callable[[torch.Tensor], torch.Tensor]:
  """The robot's mapping (`Robot.control`) of (..., nu) actions to controls on `device`: `myosuite`
  (`actions_to_ctrl`, the muscles of `model` get the sigmoid) or `ctrlrange` (`ctrlrange_to_ctrl` over
  `model.actuator_ctrlrange`)."""
  if control == "myosuite":
    muscle = torch.tensor(muscle_actuators(model), device=device)
    return lambda actions: actions_to_ctrl(actions, muscle)
  if control == "ctrlrange":
    low, high = torch.tensor(model.actuator_ctrlrange.T, dtype=torch.float32, device=device)
    mid, half = 0.5 * (high + low), 0.5 * (high - low)
    return lambda actions: ctrlrange_to_ctrl(actions, mid, half)
  raise unknown_value("control mapping", control, ("myosuite", "ctrlrange"))
