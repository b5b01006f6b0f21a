"""Per-task tables on the device and the per-step quantities every task term reads.

`TaskTable` holds the references of the batch's tasks padded to a common length, so a world's target is one
gather: task `task_of_world[w]`, frame `min(step[w], nframe[task] - 1)` (the last frame is held after the end).
`StepContext` is computed once per control step from the physics state and the table; observation, reward,
termination and metric terms are pure functions of it.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np
import torch

from myodex_warp.errors import MyoDexError
from myodex_warp.mdp import math as mdp_math
from myodex_warp.sim.robots import MYOHAND
from myodex_warp.sim.scene import TaskScene


@dataclass
class TaskTable:
  """References and constants of T tasks, on one device.

  Attributes:
    names: the T task names.
    robot: (T, F, nref) target qpos[:nref] of the hand reference (MyoDM: 29; TCDM's has none: 0), padded by
      repeating the last frame.
    object: (T, F, 7) target object position and quaternion (the position as `targets` defines it, TARGETS).
    nframe: (T,) frames of each reference.
    qpos_init: (T, nq) start qpos, float64 so that MuJoCo C resets to it exactly; qvel_init: (T, nv) likewise.
    qpos_ref: (T, F, nq) qpos of each reference frame (hand and object posed there), float64; None where the
      references hold no hand posture (TCDM).
    lift_z: (T,) lift-bonus height.
    lifted_z: (T,) the height the `lifted` metric counts, 2 cm above the object's COM at the start state.
    vocab_index: (T,) each task's index in the one-hot vocabulary.
    episode_length: (T,) control steps of each task's episodes.
    success_frames: (T,) the frames an episode's success is the share of (`mdp/metrics.py`).
    control_dt: (T,) seconds per control step (the model's timestep × physics steps), the reference clock's.
    nrobot: the robot's joints, first in qpos; the object's three slides and three hinges follow.
    hold_last: whether an episode's success holds the object's last position for its frames after the
      episode stops (TCDM's `obj_success`), instead of counting them as failures (the paper's S).
  """

  names: tuple[str, ...]
  robot: torch.Tensor
  object: torch.Tensor
  nframe: torch.Tensor
  qpos_init: torch.Tensor
  qpos_ref: torch.Tensor | None
  lift_z: torch.Tensor
  lifted_z: torch.Tensor
  vocab_index: torch.Tensor
  episode_length: torch.Tensor
  success_frames: torch.Tensor
  control_dt: torch.Tensor
  qvel_init: torch.Tensor
  pregrasp_frame: torch.Tensor
  """(ntask,) the reference frame each task's start state is (`TaskScene.pregrasp_frame`)."""
  nrobot: int
  hold_last: bool

  @staticmethod
  def build(
    scenes: list[TaskScene], vocabulary: tuple[str, ...], device: str, targets: str = "reachable", episode_length: int = 75, nsubstep: int = 10
  ) -> TaskTable:
    """The table of `scenes`; `episode_length` 0 gives each task its own (TCDM's L − 1)."""
    nframe_max = max(s.reference.nframe for s in scenes)

    def padded(arrays: list[np.ndarray], dtype: torch.dtype = torch.float32) -> torch.Tensor:
      out = np.stack([np.concatenate([a, np.repeat(a[-1:], nframe_max - len(a), axis=0)]) for a in arrays])
      return torch.tensor(out, dtype=dtype, device=device)

    lengths = [episode_length or s.episode_length for s in scenes]
    if None in lengths:
      lacking = [s.name for s, n in zip(scenes, lengths) if n is None]
      raise MyoDexError(f"episode_length 0 gives each task the length of its own, which {lacking} have not; give the number of control steps (75)")
    own_frames = [s.success_frames for s in scenes]
    hold_last = all(n is not None for n in own_frames)
    references = [s.reference_qpos for s in scenes]
    return TaskTable(
      names=tuple(s.name for s in scenes),
      robot=padded([s.reference.robot for s in scenes]),
      object=padded([s.object_targets(targets) for s in scenes]),
      nframe=torch.tensor([s.reference.nframe for s in scenes], device=device),
      qpos_init=torch.tensor(np.stack([s.qpos_init for s in scenes]), dtype=torch.float64, device=device),
      qpos_ref=padded(references, torch.float64) if all(r is not None for r in references) else None,
      lift_z=torch.tensor([s.lift_z for s in scenes], dtype=torch.float32, device=device),
      lifted_z=torch.tensor([s.lifted_z for s in scenes], dtype=torch.float32, device=device),
      vocab_index=torch.tensor([vocabulary.index(s.name) for s in scenes], device=device),
      episode_length=torch.tensor(lengths, device=device),
      success_frames=torch.tensor(own_frames if hold_last else lengths, device=device),
      control_dt=torch.tensor([s.model.opt.timestep * nsubstep for s in scenes], dtype=torch.float32, device=device),
      qvel_init=torch.tensor(np.stack([s.qvel_init for s in scenes]), dtype=torch.float64, device=device),
      pregrasp_frame=torch.tensor([s.pregrasp_frame for s in scenes], device=device),
      nrobot=scenes[0].robot.nrobot,
      hold_last=hold_last,
    )

  def frame(self, task: torch.Tensor, step: torch.Tensor) -> torch.Tensor:
    """The reference frame (nworld,) of each world at control step `step`, holding the last frame."""
    return torch.minimum(step, self.nframe[task] - 1)

  def arm_frame(self, task: torch.Tensor, step: torch.Tensor) -> torch.Tensor:
    """The reference frame (nworld,) whose arm pose the residual arm adds its action to at control step `step`:
    the reference's, but the pre-grasp's own frame until the reference reaches it, so that the arm never goes
    back along the approach the pre-grasp has already made (its first frames hold the hand beyond MyoSuite's
    0.25 m hand test)."""
    return self.frame(task, torch.maximum(step, self.pregrasp_frame[task]))


@dataclass
class StepContext:
  """What the task terms read at one control step; every tensor has nworld rows.

  Attributes:
    qpos: (nworld, nq); qvel: (nworld, nv); act: (nworld, na).
    step: (nworld,) control steps since the world's reset (its reference clock).
    task: (nworld,) index into the TaskTable.
    obj_pos: (nworld, 3) object COM (xipos of the object body); obj_quat: (nworld, 4) its inertial frame.
    wrist_pos: (nworld, 3) COM of the robot's palm body (MyoHand's lunate, MyoSuite's wrist; Adroit's palm).
    target_pos, target_quat: (nworld, 3), (nworld, 4) the reference object pose at this step.
    target_robot: (nworld, nref) the reference qpos[:nref] at this step (nref 0 without a hand reference).
    rot_diff: (nworld, 4) obj_quat ⊗ conj(target_quat), the rotation from target to object.
    pos_err: (nworld,) ‖obj_pos − target_pos‖; rot_err: (nworld,) MyoSuite's rotation distance (rad).
    hand_obj_dist: (nworld,) ‖obj_pos − wrist_pos‖.
    lift_z: (nworld,) the world's lift-bonus height.
    lifted_z: (nworld,) the height the world's `lifted` metric counts.
    finite: (nworld,) bool, whether qpos, qvel and act are all finite.
    hand_points: (nworld, P, 3) COMs of the robot's `point_bodies` (P = 0 for a robot without).
  """

  qpos: torch.Tensor
  qvel: torch.Tensor
  act: torch.Tensor
  step: torch.Tensor
  task: torch.Tensor
  obj_pos: torch.Tensor
  obj_quat: torch.Tensor
  wrist_pos: torch.Tensor
  target_pos: torch.Tensor
  target_quat: torch.Tensor
  target_robot: torch.Tensor
  rot_diff: torch.Tensor
  pos_err: torch.Tensor
  rot_err: torch.Tensor
  hand_obj_dist: torch.Tensor
  lift_z: torch.Tensor
  lifted_z: torch.Tensor
  finite: torch.Tensor
  table: TaskTable
  hand_points: torch.Tensor


def step_context(
  table: TaskTable,
  task: torch.Tensor,
  step: torch.Tensor,
  qpos: torch.Tensor,
  qvel: torch.Tensor,
  act: torch.Tensor,
  xipos: torch.Tensor,
  ximat: torch.Tensor,
  object_body: int,
  wrist_body: int,
  point_bodies: torch.Tensor | None = None,
) -> StepContext:
  """Gathers the targets and computes the errors of one control step.

  Args:
    xipos: (nworld, nbody, 3) and ximat: (nworld, nbody, 3, 3), the kinematics of `qpos`.
    point_bodies: (P,) ids of the bodies `hand_points` holds, or None for none.
  """
  frame = table.frame(task, step)
  target = table.object[task, frame]
  # Copies, not views (a concatenation is always a copy): the physics state is overwritten by the next step
  # and when finished worlds reset.
  state = torch.cat((qpos, qvel, act), -1).float()
  nq, nv = qpos.shape[-1], qvel.shape[-1]
  obj_pos = xipos[:, object_body].to(torch.float32, copy=True)
  wrist_pos = xipos[:, wrist_body].to(torch.float32, copy=True)
  obj_quat = mdp_math.mat_to_quat(ximat[:, object_body].float())
  rot_diff = mdp_math.quat_mul_conj(obj_quat, target[:, 3:])
  return StepContext(
    qpos=state[:, :nq],
    qvel=state[:, nq : nq + nv],
    act=state[:, nq + nv :],
    step=step,
    task=task,
    obj_pos=obj_pos,
    obj_quat=obj_quat,
    wrist_pos=wrist_pos,
    target_pos=target[:, :3],
    target_quat=target[:, 3:],
    target_robot=table.robot[task, frame],
    rot_diff=rot_diff,
    pos_err=torch.linalg.vector_norm(obj_pos - target[:, :3], dim=-1),
    rot_err=mdp_math.diff_angle(rot_diff),
    hand_obj_dist=torch.linalg.vector_norm(obj_pos - wrist_pos, dim=-1),
    lift_z=table.lift_z[task],
    lifted_z=table.lifted_z[task],
    finite=torch.isfinite(state).all(-1),
    table=table,
    # Without point bodies an empty view, which costs no operation and holds nothing a later step overwrites.
    hand_points=xipos[:, :0] if point_bodies is None else xipos[:, point_bodies].to(torch.float32, copy=True),
  )


def where_context(mask: torch.Tensor, a: StepContext, b: StepContext) -> StepContext:
  """Rows of `a` where `mask` (nworld,) is set, of `b` elsewhere; for contexts of the same worlds and table."""
  fields = {}
  for f in dataclasses.fields(StepContext):
    x, y = getattr(a, f.name), getattr(b, f.name)
    # Fields that are one object in both (the task indices, the table) need no selection.
    fields[f.name] = x if x is y else torch.where(mask.view(-1, *(1,) * (x.dim() - 1)), x, y)
  return StepContext(**fields)


OBJECT_SLIDES = slice(MYOHAND.nrobot, MYOHAND.nrobot + 3)
"""The object's three slides in the qpos of a MyoDM scene; `object_slides` gives those of any batch."""


def object_slides(ctx: StepContext) -> slice:
  """The object's three slides in qpos and qvel, after the robot's joints."""
  return slice(ctx.table.nrobot, ctx.table.nrobot + 3)


def object_hinges(ctx: StepContext) -> slice:
  """The object's three hinges (about x, then y, then z) in qpos and qvel, after its slides."""
  return slice(ctx.table.nrobot + 3, ctx.table.nrobot + 6)


def hand_points(ctx: StepContext, user: str, remedy: str) -> torch.Tensor:
  """`ctx.hand_points` (nworld, P, 3) for a term that needs them; a robot without point bodies is an error naming
  `user` and what to do (`remedy`)."""
  if ctx.hand_points.shape[1] == 0:
    raise MyoDexError(f"{user} needs a robot with point bodies (Robot.point_bodies); {remedy}")
  return ctx.hand_points


def hand_reference(ctx: StepContext) -> slice:
  """The joints the hand reference `target_robot` describes: the first nref of qpos (none for TCDM's)."""
  return slice(0, ctx.target_robot.shape[-1])
