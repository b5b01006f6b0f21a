"""Task scenes: one task's MjModel, its reference and its start state, for each task family.

`load_task` builds the scene of any task with its family's builder (`BUILDERS`):

- MyoDM (robot `myohand`): the project's template `assets/scene.xml`, rendered for one object into the asset
  cache beside MyoSuite's `myohand_tabletop.xml` (whose include and mesh paths are relative to it) and compiled
  with MuJoCo. The result is identical to the model MyoSuite 2.12.2's `TrackEnv` builds (SPEC §2): nq = nv = 35,
  nu = 45, na = 39, 39 tendons, 315 wraps. It starts at the reference's pre-grasp, at rest.
- Adroit (robot `adroit`): TCDM's table, Adroit and object (`sim/adroit.py`), nq = nv = 36 and nu = 30 for the
  object tasks; the reference is TCDM's trajectory (`tasks/tcdm.py`) and an episode starts at one of its `s_0`
  states, `motion_planned` (PGDM's) by default, with its velocities.
"""

from __future__ import annotations

import copy
import functools
import os
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import mujoco
import numpy as np

from myodex_warp.errors import MyoDexError, unknown_value
from myodex_warp.files import atomic_write_text
from myodex_warp.sim import adroit, assets
from myodex_warp.sim import mount as mount_lib
from myodex_warp.sim.mount import MountCfg
from myodex_warp.sim.robots import MYOHAND, Robot, get_robot
from myodex_warp.tasks import registry
from myodex_warp.tasks.reference import NROBOT, Reference, load_reference, pregrasp_qpos, reference_qpos
from myodex_warp.tasks.tcdm import Trajectory, load_trajectory

SCENE_TEMPLATE = assets.PROJECT_ROOT / "assets" / "scene.xml"
LIFT_THRESHOLD = 0.02
"""The lift bonus needs object and target 2 cm above the object's resting COM height (MyoSuite's value)."""
TARGETS = ("reachable", "myosuite")
"""What the object's target pose is (SPEC §3). The task terms compare the object's inertial frame (its COM
`xipos` and the orientation of `ximat`) with the target. `reachable`: the inertial frame's pose when a reference
frame is written into the object's joints, which a perfect replay of the reference meets exactly. `myosuite`:
MyoSuite 2.12.2's literal comparison with the frame's joint-space pose, which that replay misses by 12-55 mm in
position and, on 88 of the 90 tasks, by 0.4-3.1 rad in orientation (the inertial frame's rotation from the body
frame)."""
TCDM_TARGETS = ("tcdm",)
"""The Adroit tasks' target pose: TCDM's own, the COM position of the trajectory and its orientation of the
object's body frame. TCDM compares them with `xipos` and `xquat`; the task terms read the inertial frame, so
the orientation is turned by the body's `body_iquat` (target ⊗ iquat), which leaves every angle between object
and target as TCDM measures it."""
FAMILY_TARGETS = {"myodm": TARGETS, "adroit": TCDM_TARGETS}
"""The target settings each task family accepts; the first is its default."""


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


def myodm_spec(obj: str, cache: str | os.PathLike | None = None, mount: MountCfg = MountCfg()) -> mujoco.MjSpec:
  """The MjSpec of `obj`'s MyoDM scene with the arm mount `mount` (`sim/mount.py`)."""
  spec = mujoco.MjSpec.from_file(str(scene_path(obj, cache)))
  mount_lib.apply(spec, mount, MYOHAND.narm)
  return spec


@functools.cache
def _compile(obj: str, cache: str | None, mount: MountCfg) -> mujoco.MjModel:
  model = myodm_spec(obj, cache, mount).compile()
  _hide_skin(model)
  return model


def compile_scene(obj: str, cache: str | os.PathLike | None = None, mount: MountCfg = MountCfg()) -> mujoco.MjModel:
  """A fresh copy of the compiled scene for `obj` with the arm mount `mount` (compiled once per process, object
  and mount)."""
  return copy.copy(_compile(obj, str(cache) if cache else None, mount))


@dataclass
class TaskScene:
  """A task ready to simulate: its model, reference, start state and the ids the task terms read."""

  task: registry.TaskSpec
  model: mujoco.MjModel
  reference: Reference | Trajectory
  """MyoDM's reference, or TCDM's trajectory; both give `object` (nframe, 7), `robot` (nframe, nref) and `nframe`."""
  qpos_init: np.ndarray
  """Start qpos (nq,): the pre-grasp."""
  object_body: int
  wrist_body: int
  """The robot's palm body (`Robot.palm_body`): MyoHand's lunate, Adroit's palm."""
  lift_z: float
  """The lift-bonus height: the object's COM height plus LIFT_THRESHOLD, at qpos0 (MyoDM) or at the start state
  (TCDM)."""
  lifted_z: float
  """The height the `lifted` metric counts: the object's COM height at the start state plus LIFT_THRESHOLD. For
  MyoDM it differs from `lift_z`, MyoSuite's, which is measured at qpos0: the pre-grasp puts waterbottle-shake1's
  COM 1.3 cm above that bonus height, so its bonus is earned at rest, and mug-drink3's and alarmclock-see1's 1 mm below
  the bonus height, so a nudge earns it."""
  reference_qpos: np.ndarray | None
  """(nframe, nq) qpos of each reference frame: the hand at its target, the object's joints at its target pose;
  None where the reference holds no hand posture (TCDM)."""
  reachable_pose: np.ndarray | None
  """(nframe, 7) the object's inertial-frame pose, COM (xipos) and quaternion of ximat (w >= 0), with each
  reference frame's hand and object pose in the joints; None without a hand posture."""
  robot: Robot = field(default_factory=lambda: get_robot("myohand"))
  qvel_init: np.ndarray | None = None
  """Start qvel (nv,); None is at rest."""
  episode_length: int | None = None
  """The task's own episode length in control steps (TCDM: L − 1); None: MyoDM's tasks take the config's."""
  success_frames: int | None = None
  """The frames TCDM's `obj_success` averages over (F − 1), the object's last position held after the episode
  stops; None: the paper's S, the episode's steps with the missing ones failures."""
  tcdm_targets: np.ndarray | None = None
  """(nframe, 7) TCDM's targets in the inertial frame (TCDM_TARGETS); None for MyoDM."""
  mount: MountCfg = MountCfg()
  """The arm mount `model` was built with (`sim/mount.py`)."""
  pregrasp_frame: int = 0
  """The reference frame the start state is. MyoDM: the frame whose hand and arm pose is the pre-grasp
  (`robot_init` is that frame exactly, 5-20 on the 90 tasks, and `object_init` its object pose); the frames before
  it are the hand's approach from 29-34 cm away, which MyoSuite's episodes, starting at the pre-grasp with the
  reference clock at 0, never show. 0 for TCDM, whose trajectories hold no hand pose."""

  def __post_init__(self):
    if self.qvel_init is None:
      self.qvel_init = np.zeros(self.model.nv)

  @property
  def name(self) -> str:
    return self.task.name

  def object_targets(self, targets: str) -> np.ndarray:
    """(nframe, 7) the target object position and quaternion of each reference frame under `targets` (one of
    the family's FAMILY_TARGETS)."""
    accepted = FAMILY_TARGETS[self.task.family]
    if targets not in accepted:
      raise unknown_value("targets", targets, accepted)
    if targets == "tcdm":
      return self.tcdm_targets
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


def _load_myodm(task: registry.TaskSpec, cache: str | os.PathLike | None, start: str, mount: MountCfg) -> TaskScene:
  """A MyoDM task at its reference's pre-grasp (it has one, whatever `start` says), with the arm mount `mount`."""
  model = compile_scene(task.object, cache, mount)
  reference = load_reference(reference_path(task, cache))
  object_body = model.body(task.object).id
  data = mujoco.MjData(model)
  mujoco.mj_forward(model, data)
  lift_z = float(data.xipos[object_body, 2]) + LIFT_THRESHOLD
  if model.nq != NROBOT + 6:
    raise MyoDexError(f"scene for {task.object} has nq {model.nq}, expected {NROBOT + 6}")
  frames_qpos = reference_qpos(reference, model.qpos0)
  # robot_init is one of the frames exactly on every MyoDM task; the nearest is taken in case a reference is not.
  pregrasp_frame = int(np.argmin(np.abs(reference.robot - reference.robot_init).max(axis=1)))
  qpos_init = pregrasp_qpos(reference, model.qpos0)
  return TaskScene(
    task=task,
    model=model,
    reference=reference,
    qpos_init=qpos_init,
    object_body=object_body,
    wrist_body=model.body(get_robot(task.robot).palm_body).id,
    lift_z=lift_z,
    lifted_z=float(inertial_poses(model, object_body, qpos_init[None])[0, 2]) + LIFT_THRESHOLD,
    reference_qpos=frames_qpos,
    reachable_pose=inertial_poses(model, object_body, frames_qpos),
    mount=mount,
    pregrasp_frame=pregrasp_frame,
  )


def _load_adroit(task: registry.TaskSpec, cache: str | os.PathLike | None, start: str, mount: MountCfg) -> TaskScene:
  """An Adroit task at TCDM's start state `start` (`tasks.tcdm.START_KEYS`); the Adroit has one mount, so `mount`
  is MyoSuite's default (`load_task` checks it)."""
  model = adroit.compile_scene(task.object, cache)
  trajectory = load_trajectory(adroit.trajectory_path(task.reference))
  qpos, qvel = trajectory.start(start)
  if qpos.shape != (model.nq,) or qvel.shape != (model.nv,):
    raise MyoDexError(f"{task.name}: the start state {start!r} has {qpos.shape[0]} positions and {qvel.shape[0]} velocities; the scene has nq {model.nq}, nv {model.nv}")
  robot = get_robot(task.robot)
  object_body = model.body(adroit.target_body(task.object)).id
  # TCDM reads the lift height after its reset, which leaves the kinematics of the start state: the bonus and the
  # `lifted` metric count from the same height.
  lift_z = float(inertial_poses(model, object_body, qpos[None])[0, 2]) + LIFT_THRESHOLD
  targets = trajectory.object.copy()
  rotation = np.empty((len(targets), 4))
  for k, quat in enumerate(targets[:, 3:]):
    mujoco.mju_mulQuat(rotation[k], quat, model.body_iquat[object_body])
  targets[:, 3:] = rotation
  return TaskScene(
    task=task,
    model=model,
    reference=trajectory,
    qpos_init=qpos,
    qvel_init=qvel,
    object_body=object_body,
    wrist_body=model.body(robot.palm_body).id,
    lift_z=lift_z,
    lifted_z=lift_z,
    reference_qpos=None,
    reachable_pose=None,
    robot=robot,
    episode_length=trajectory.length - 1,
    success_frames=trajectory.nframe - 1,
    tcdm_targets=targets,
  )


@dataclass(frozen=True)
class SceneBuilder:
  """How a task family's scenes are built: what the task loader and the mixed model (`sim/mixed.py`) call."""

  load: Callable[[registry.TaskSpec, str | os.PathLike | None, str, MountCfg], TaskScene]
  """The task's scene at a start state (task, cache, start, mount)."""
  spec: Callable[[str, str | os.PathLike | None, MountCfg], mujoco.MjSpec]
  """The uncompiled scene of an object (object, cache, mount)."""
  compile: Callable[[str, str | os.PathLike | None, MountCfg], mujoco.MjModel]
  """A fresh copy of the compiled scene of an object (object, cache, mount)."""
  object_body: Callable[[str], str]
  """The name of the body the targets of an object's tasks describe."""
  directory: Callable[[str | os.PathLike | None], Path]
  """The directory the spec's relative mesh files resolve against (cache)."""
  finish: Callable[[mujoco.MjModel], None]
  """What a compiled spec needs to equal the family's compiled scenes."""
  frames: Callable[[registry.TaskSpec, str | os.PathLike | None], int]
  """The number of frames of a task's reference (task, cache), without building its scene."""


def _hide_skin(model: mujoco.MjModel) -> None:
  # MyoSuite's TrackEnv hides the skin of the body ("body" geom); do the same so the models agree.
  model.geom_rgba[model.geom(mount_lib.SKIN_GEOM).id, 3] = 0.0


BUILDERS = {
  "myodm": SceneBuilder(
    load=_load_myodm,
    spec=myodm_spec,
    compile=compile_scene,
    object_body=lambda obj: obj,
    directory=hand_dir,
    finish=_hide_skin,
    frames=lambda task, cache: load_reference(reference_path(task, cache)).nframe,
  ),
  "adroit": SceneBuilder(
    load=_load_adroit,
    # The Adroit's scenes have one mount; `_load_adroit` refuses another.
    spec=lambda obj, cache, mount: adroit.scene_spec(obj, cache),
    compile=lambda obj, cache, mount: adroit.compile_scene(obj, cache),
    object_body=adroit.target_body,
    directory=lambda cache: adroit.ASSETS_DIR,
    finish=lambda model: None,
    frames=lambda task, cache: load_trajectory(adroit.trajectory_path(task.reference)).nframe,
  ),
}


def load_task(
  name: str | registry.TaskSpec, cache: str | os.PathLike | None = None, start: str = "motion_planned", mount: MountCfg = MountCfg()
) -> TaskScene:
  """Compiles the scene of a task (name or MyoSuite id) and loads its reference; an Adroit task starts at TCDM's
  start state `start` (`motion_planned` or `initialized`), a MyoDM task at its one pre-grasp. `mount` is the
  MyoHand's arm mount (`sim/mount.py`; MyoSuite's by default)."""
  task = name if isinstance(name, registry.TaskSpec) else registry.get_task(name)
  mount_lib.check(mount, task.family)
  return BUILDERS[task.family].load(task, cache, start, mount)


def reference_frames(name: str | registry.TaskSpec, cache: str | os.PathLike | None = None) -> int:
  """The number of frames of a task's reference file."""
  task = name if isinstance(name, registry.TaskSpec) else registry.get_task(name)
  return BUILDERS[task.family].frames(task, cache)


def object_geoms(model: mujoco.MjModel, body: int) -> np.ndarray:
  """Ids of the geoms of the object body: the visual mesh first, then the convex pieces."""
  return np.flatnonzero(model.geom_bodyid == body)


def model_info(scene: TaskScene) -> dict:
  """Dimensions of a task's model, as `myodex info` prints them."""
  m = scene.model
  # The object body holds its visual mesh first, then its convex pieces.
  pieces = object_geoms(m, scene.object_body)[1:]
  own_length = {} if scene.episode_length is None else {"episode_length": scene.episode_length}
  return {
    "task": scene.task.name,
    "id": scene.task.id,
    "family": scene.task.family,
    "robot": scene.robot.name,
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
    **own_length,
  }
