"""MyoDM scenes: one task's MjModel, its reference and its pre-grasp state.

The scene is the project's template `assets/scene.xml`, rendered for one object into the asset cache beside
MyoSuite's `myohand_tabletop.xml` (whose include and mesh paths are relative to it) and compiled with MuJoCo.
The result is identical to the model MyoSuite 2.12.2's `TrackEnv` builds (SPEC §2): nq = nv = 35, nu = 45,
na = 39, 39 tendons, 315 wraps.
"""

from __future__ import annotations

import copy
import functools
import os
from dataclasses import dataclass
from pathlib import Path

import mujoco
import numpy as np

from myodex_warp.errors import MyoDexError, unknown_value
from myodex_warp.files import atomic_write_text
from myodex_warp.sim import assets
from myodex_warp.tasks import registry
from myodex_warp.tasks.reference import NROBOT, Reference, load_reference, pregrasp_qpos, reference_qpos

SCENE_TEMPLATE = assets.PROJECT_ROOT / "assets" / "scene.xml"
NARM = 6
"""The arm mount's joints and position actuators come first: qpos[:6], ctrl[:6]."""
LIFT_THRESHOLD = 0.02
"""The lift bonus needs object and target 2 cm above the object's resting COM height (MyoSuite's value)."""
WRIST_BODY = "lunate"
TARGETS = ("reachable", "myosuite")
"""What the object's target pose is (SPEC §3). The task terms compare the object's inertial frame (its COM
`xipos` and the orientation of `ximat`) with the target. `reachable`: the inertial frame's pose when a reference
frame is written into the object's joints, which a perfect replay of the reference meets exactly. `myosuite`:
MyoSuite 2.12.2's literal comparison with the frame's joint-space pose, which that replay misses by 12-55 mm in
position and, on 88 of the 90 tasks, by 0.4-3.1 rad in orientation (the inertial frame's rotation from the body
frame)."""


def hand_dir(cache: str | os.PathLike | None = None) -> Path:
  return assets.myosuite_dir(cache) / "envs" / "myo" / "assets" / "hand"


def reference_path(task: registry.TaskSpec, cache: str | os.PathLike | None = None) -> Path:
  return assets.myosuite_dir(cache) / "envs" / "myo" / "myodm" / "data" / task.reference


def object_dir(obj: str, cache: str | os.PathLike | None = None) -> Path:
  return assets.myosuite_dir(cache) / "simhive" / "object_sim" / obj


def scene_path(obj: str, cache: str | os.PathLike | None = None) -> Path:
  """Renders the scene template for `obj` into the cache (atomically) and returns the file's path."""
  if not object_dir(obj, cache).is_dir():
    known = sorted(p.name for p in object_dir("", cache).iterdir() if p.is_dir())
    raise MyoDexError(f"unknown object {obj!r}; accepted: {', '.join(known)}")
  directory = hand_dir(cache)
  path = directory / f"myodex_{obj}.xml"
  text = SCENE_TEMPLATE.read_text().replace("{object}", obj)
  if not path.exists() or path.read_text() != text:
    atomic_write_text(path, text)
  return path


@functools.cache
def _compile(obj: str, cache: str | None) -> mujoco.MjModel:
  model = mujoco.MjModel.from_xml_path(str(scene_path(obj, cache)))
  # MyoSuite's TrackEnv hides the skin of the hand ("body" geom); do the same so the models agree.
  model.geom_rgba[model.geom("body").id, 3] = 0.0
  return model


def compile_scene(obj: str, cache: str | os.PathLike | None = None) -> mujoco.MjModel:
  """A fresh copy of the compiled scene for `obj` (compiled once per process and object)."""
  return copy.copy(_compile(obj, str(cache) if cache else None))


@dataclass
class TaskScene:
  """A task ready to simulate: its model, reference, pre-grasp state and the ids the task terms read."""

  task: registry.TaskSpec
  model: mujoco.MjModel
  reference: Reference
  qpos_init: np.ndarray
  """Pre-grasp qpos (nq,)."""
  object_body: int
  wrist_body: int
  lift_z: float
  """Object COM height at qpos0 plus LIFT_THRESHOLD."""
  reference_qpos: np.ndarray
  """(nframe, nq) qpos of each reference frame: the hand at its target, the object's joints at its target pose."""
  reachable_pose: np.ndarray
  """(nframe, 7) the object's inertial-frame pose, COM (xipos) and quaternion of ximat (w >= 0), with each
  reference frame's hand and object pose in the joints."""

  @property
  def name(self) -> str:
    return self.task.name

  def object_targets(self, targets: str) -> np.ndarray:
    """(nframe, 7) the target object position and quaternion of each reference frame under `targets` (TARGETS)."""
    if targets not in TARGETS:
      raise unknown_value("targets", targets, TARGETS)
    return self.reference.object if targets == "myosuite" else self.reachable_pose


def inertial_poses(model: mujoco.MjModel, body: int, qpos: np.ndarray) -> np.ndarray:
  """(n, 7) the inertial frame of `body`, COM (xipos) and quaternion of ximat with w >= 0, at each of the states
  qpos (n, nq), by forward kinematics."""
  data = mujoco.MjData(model)
  out = np.empty((len(qpos), 7))
  for i, q in enumerate(qpos):
    data.qpos[:] = q
    mujoco.mj_kinematics(model, data)
    out[i, :3] = data.xipos[body]
    mujoco.mju_mat2Quat(out[i, 3:], data.ximat[body])
  out[:, 3:] *= np.where(out[:, 3:4] < 0, -1.0, 1.0)
  return out


def load_task(name: str | registry.TaskSpec, cache: str | os.PathLike | None = None) -> TaskScene:
  """Compiles the scene of a task (paper name or MyoSuite id) and loads its reference."""
  task = name if isinstance(name, registry.TaskSpec) else registry.get_task(name)
  model = compile_scene(task.object, cache)
  reference = load_reference(reference_path(task, cache))
  object_body = model.body(task.object).id
  data = mujoco.MjData(model)
  mujoco.mj_forward(model, data)
  lift_z = float(data.xipos[object_body, 2]) + LIFT_THRESHOLD
  if model.nq != NROBOT + 6:
    raise MyoDexError(f"scene for {task.object} has nq {model.nq}, expected {NROBOT + 6}")
  frames_qpos = reference_qpos(reference, model.qpos0)
  return TaskScene(
    task=task,
    model=model,
    reference=reference,
    qpos_init=pregrasp_qpos(reference, model.qpos0),
    object_body=object_body,
    wrist_body=model.body(WRIST_BODY).id,
    lift_z=lift_z,
    reference_qpos=frames_qpos,
    reachable_pose=inertial_poses(model, object_body, frames_qpos),
  )


def object_geoms(model: mujoco.MjModel, body: int) -> np.ndarray:
  """Ids of the geoms of the object body: the visual mesh first, then the convex pieces."""
  return np.flatnonzero(model.geom_bodyid == body)


def model_info(scene: TaskScene) -> dict:
  """Dimensions of a task's model, as `myodex info` prints them."""
  m = scene.model
  pieces = [g for g in object_geoms(m, scene.object_body) if m.geom_group[g] == 3]
  return {
    "task": scene.task.name,
    "id": scene.task.id,
    "object": scene.task.object,
    "nq": m.nq,
    "nv": m.nv,
    "nu": m.nu,
    "na": m.na,
    "nbody": m.nbody,
    "ngeom": m.ngeom,
    "ntendon": m.ntendon,
    "nwrap": m.nwrap,
    "nmesh": m.nmesh,
    "object_pieces": len(pieces),
    "timestep": m.opt.timestep,
    "reference_frames": scene.reference.nframe,
  }
