"""Reference trajectories of MyoDM tasks and the pre-grasp state they start from.

A reference file `MyoHand_<object>_<motion>.npz` holds

  time        (N,)     seconds, spaced by the control step (0.02 s)
  robot       (N, 29)  target qpos[:29] (arm mount and hand)
  object      (N, 7)   target object position and quaternion (w, x, y, z)
  robot_init  (29,)    pre-grasp qpos[:29]
  object_init (7,)     pre-grasp object position and quaternion

At control step k (time k * 0.02 s) the target is frame min(k, N - 1): after the end the last frame is held.
"""

from __future__ import annotations

import zipfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from myodex_warp.errors import MyoDexError

NROBOT = 29
NOBJECT_QPOS = 6
_KEYS = ("time", "robot", "object", "robot_init", "object_init")


@dataclass(frozen=True)
class Reference:
  """A validated reference trajectory (arrays as in the module docstring, float64)."""

  time: np.ndarray
  robot: np.ndarray
  object: np.ndarray
  robot_init: np.ndarray
  object_init: np.ndarray

  @property
  def nframe(self) -> int:
    return int(self.time.shape[0])

  def frame(self, step: int | np.ndarray) -> np.ndarray | int:
    """The reference frame at control step `step`, holding the last frame after the end."""
    return np.minimum(step, self.nframe - 1)


def load_reference(path: str | Path) -> Reference:
  """Loads and checks a reference file, raising `MyoDexError` that names the file and the problem."""
  path = Path(path)
  if not path.exists():
    raise MyoDexError(f"reference file {path} does not exist; delete the asset cache entry and fetch again (`myodex assets fetch` keeps a complete entry as it is)")
  try:
    with np.load(path) as npz:
      raw = {k: np.asarray(npz[k], dtype=np.float64) for k in npz.files}
  except (OSError, ValueError, EOFError, zipfile.BadZipFile) as e:
    raise MyoDexError(f"reference file {path} is corrupt or truncated ({e}); delete the asset cache entry and fetch again") from None
  missing = [k for k in _KEYS if k not in raw]
  if missing:
    raise MyoDexError(f"reference file {path} lacks the keys {missing}; a MyoDM reference has {list(_KEYS)}")
  n = raw["time"].shape[0] if raw["time"].ndim == 1 else -1
  expected = {"time": (n,), "robot": (n, NROBOT), "object": (n, 7), "robot_init": (NROBOT,), "object_init": (7,)}
  for key, shape in expected.items():
    if raw[key].shape != shape or n < 1:
      raise MyoDexError(f"reference file {path}: {key} has shape {raw[key].shape}, expected {shape} (N frames)")
    if not np.all(np.isfinite(raw[key])):
      raise MyoDexError(f"reference file {path}: {key} holds non-finite values")
  return Reference(**{k: raw[k] for k in _KEYS})


def quat2euler(quat: np.ndarray) -> np.ndarray:
  """MyoSuite's quaternion (w, x, y, z) to Euler angles, as its object hinges OBJRx, OBJRy, OBJRz take them.

  This is `myosuite.utils.quat_math.quat2euler` (quat2mat then mat2euler), reproduced so that the pre-grasp
  state matches MyoSuite's to the last bit.
  """
  quat = np.asarray(quat, dtype=np.float64)
  w, x, y, z = quat[..., 0], quat[..., 1], quat[..., 2], quat[..., 3]
  s = 2.0 / np.sum(quat * quat, axis=-1)
  X, Y, Z = x * s, y * s, z * s
  wX, wY, wZ = w * X, w * Y, w * Z
  xX, xY, xZ = x * X, x * Y, x * Z
  yY, yZ, zZ = y * Y, y * Z, z * Z
  mat = np.empty(quat.shape[:-1] + (3, 3))
  mat[..., 0, 0] = 1.0 - (yY + zZ)
  mat[..., 0, 1] = xY - wZ
  mat[..., 0, 2] = xZ + wY
  mat[..., 1, 0] = xY + wZ
  mat[..., 1, 1] = 1.0 - (xX + zZ)
  mat[..., 1, 2] = yZ - wX
  mat[..., 2, 0] = xZ - wY
  mat[..., 2, 1] = yZ + wX
  mat[..., 2, 2] = 1.0 - (xX + yY)
  cy = np.sqrt(mat[..., 2, 2] ** 2 + mat[..., 1, 2] ** 2)
  regular = cy > np.finfo(np.float64).eps * 4.0
  euler = np.empty(quat.shape[:-1] + (3,))
  euler[..., 2] = np.where(regular, -np.arctan2(mat[..., 0, 1], mat[..., 0, 0]), -np.arctan2(-mat[..., 1, 0], mat[..., 1, 1]))
  euler[..., 1] = -np.arctan2(-mat[..., 0, 2], cy)
  euler[..., 0] = np.where(regular, -np.arctan2(mat[..., 1, 2], mat[..., 2, 2]), 0.0)
  return euler


def posed_qpos(robot: np.ndarray, object_pose: np.ndarray, qpos0: np.ndarray) -> np.ndarray:
  """qpos (..., nq) of robot (..., 29) and the object's slides and hinges from object_pose (..., 7), the rest qpos0."""
  qpos = np.broadcast_to(np.asarray(qpos0, dtype=np.float64), (*robot.shape[:-1], len(qpos0))).copy()
  qpos[..., :NROBOT] = robot
  qpos[..., NROBOT : NROBOT + 3] = object_pose[..., :3]
  qpos[..., NROBOT + 3 : NROBOT + 6] = quat2euler(object_pose[..., 3:])
  return qpos


def pregrasp_qpos(reference: Reference, qpos0: np.ndarray) -> np.ndarray:
  """The pre-grasp qpos (nq,): robot_init, then the object slides and hinges from object_init."""
  return posed_qpos(reference.robot_init, reference.object_init, qpos0)


def reference_qpos(reference: Reference, qpos0: np.ndarray) -> np.ndarray:
  """The qpos (nframe, nq) of every frame: the hand at its target, the object at its target pose."""
  return posed_qpos(reference.robot, reference.object, qpos0)
