"""What MuJoCo's viewer draws of a model, and where the target ghost goes: shared by the USD and video exports."""

from __future__ import annotations

import mujoco
import numpy as np

VISIBLE_GROUPS = (0, 1, 2)
"""Geom groups MuJoCo's viewer shows by default (`mjvOption.geomgroup`); groups 3-5 hold collision geometry."""
GHOST_COLOR = (0.2, 0.85, 0.3)
GHOST_OPACITY = 0.3
_DEFAULT_RGBA = (0.5, 0.5, 0.5, 1.0)


def geom_rgba(model: mujoco.MjModel, g: int) -> np.ndarray:
  """The colour MuJoCo draws geom `g` with: its material's, unless the geom's own rgba is not the default."""
  rgba = model.geom_rgba[g]
  if model.geom_matid[g] >= 0 and tuple(rgba) == _DEFAULT_RGBA:
    return model.mat_rgba[model.geom_matid[g]]
  return rgba


def visible_geoms(model: mujoco.MjModel) -> np.ndarray:
  """Ids of the geoms MuJoCo's viewer draws by default: groups 0-2 with a colour that is not transparent."""
  return np.array(
    [g for g in range(model.ngeom) if model.geom_group[g] in VISIBLE_GROUPS and geom_rgba(model, g)[3] > 0],
    dtype=np.int64,
  )


def quat_to_mat(quat: np.ndarray) -> np.ndarray:
  """Rotation matrices (..., 3, 3) of unit quaternions (..., 4) in MuJoCo's (w, x, y, z) order."""
  q = quat / np.linalg.norm(quat, axis=-1, keepdims=True)
  w, x, y, z = np.moveaxis(q, -1, 0)
  return np.stack(
    [
      np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], axis=-1),
      np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], axis=-1),
      np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], axis=-1),
    ],
    axis=-2,
  )


def ghost_body_pose(model: mujoco.MjModel, body: int, pos: np.ndarray, quat: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
  """The object body frame's position (..., 3) and rotation (..., 3, 3) that put its inertial frame at the target.

  MyoDM's target is the pose of the object's inertial frame (TrackEnv compares it with `xipos` and `ximat`), so
  the body frame is the target composed with the inverse of the inertial frame's pose in the body
  (`body_ipos`, `body_iquat`): R_body = R_target R_i^T and p_body = p_target - R_body ipos.
  pos: (..., 3), quat: (..., 4) as (w, x, y, z).
  """
  rot_inertial = quat_to_mat(model.body_iquat[body])
  rot = quat_to_mat(np.asarray(quat, dtype=np.float64)) @ rot_inertial.T
  origin = np.asarray(pos, dtype=np.float64) - rot @ model.body_ipos[body]
  return origin, rot
