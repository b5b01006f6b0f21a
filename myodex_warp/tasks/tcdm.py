"""TCDM's trajectory files, the references of the Adroit tasks: the object's targets and the start states.

A trajectory `<domain>_<motion>.npz` (`assets/tcdm/trajectories/`, from TCDM d9bf981) holds

  object_translation (F, 3)   the target of the object's COM (`xipos`) in each frame
  object_orientation (F, 4)   the target orientation of the object's body frame (`xquat`), w x y z
  length             ()       L: an episode is L - 1 control steps, and at step k the target is frame k
  SIM_SUBSTEPS       ()       physics steps per control step (10)
  DATA_SUBSTEPS      ()       frames per control step (1)
  s_0                a pickled dict of start states: `initialized` and `motion_planned` (PGDM's pre-grasp, which
                     also holds the planner's `actions`), each {position (nq,), velocity (nv,)}

For 40 tasks L is F; alarmclock-lift, duck-lift and waterbottle-lift stop earlier (L 25, 21, 20 of F 40, 38,
42), and TCDM's `obj_success` still counts their F - 1 frames (`mdp/metrics.py`). The orientations are
normalised on loading, as TCDM's quaternion library does before it measures an angle.
"""

from __future__ import annotations

import pickle
import zipfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from myodex_warp.errors import MyoDexError, unknown_value

START_KEYS = ("motion_planned", "initialized")
"""The start states of `s_0` an episode may start from; PGDM starts from `motion_planned`."""
_KEYS = ("object_translation", "object_orientation", "length", "SIM_SUBSTEPS", "DATA_SUBSTEPS", "s_0")


@dataclass(frozen=True)
class Trajectory:
  """A validated TCDM trajectory (float64 arrays)."""

  object: np.ndarray
  """(F, 7) the object's target per frame: COM position, then the body frame's unit quaternion (w, x, y, z)."""
  length: int
  """L: episodes are L - 1 control steps."""
  substeps: int
  """Physics steps per control step."""
  starts: dict[str, tuple[np.ndarray, np.ndarray]]
  """(qpos (nq,), qvel (nv,)) of each start state of START_KEYS."""

  @property
  def nframe(self) -> int:
    return int(self.object.shape[0])

  @property
  def robot(self) -> np.ndarray:
    """(F, 0): TCDM's trajectories hold no hand posture, so the terms that compare the hand with one see none."""
    return np.zeros((self.nframe, 0))

  def start(self, key: str) -> tuple[np.ndarray, np.ndarray]:
    """The start state `key` (START_KEYS): qpos (nq,) and qvel (nv,)."""
    if key not in START_KEYS:
      raise unknown_value("TCDM start state (pregrasp)", key, START_KEYS)
    return self.starts[key]


def load_trajectory(path: str | Path) -> Trajectory:
  """Loads and checks a TCDM trajectory, raising MyoDexError that names the file and the problem."""
  path = Path(path)
  if not path.exists():
    raise MyoDexError(f"TCDM trajectory {path} does not exist; the Adroit tasks' trajectories are part of the project (assets/tcdm/trajectories)")
  try:
    with np.load(path, allow_pickle=True) as npz:
      raw = {k: npz[k] for k in npz.files}
  except (OSError, ValueError, EOFError, zipfile.BadZipFile, pickle.UnpicklingError) as e:
    raise MyoDexError(f"TCDM trajectory {path} is corrupt or truncated ({e})") from None
  missing = [k for k in _KEYS if k not in raw]
  if missing:
    raise MyoDexError(f"TCDM trajectory {path} lacks the keys {missing}; a TCDM trajectory has {list(_KEYS)}")
  position = np.asarray(raw["object_translation"], dtype=np.float64)
  orientation = np.asarray(raw["object_orientation"], dtype=np.float64)
  nframe = position.shape[0]
  if position.shape != (nframe, 3) or orientation.shape != (nframe, 4) or nframe < 2:
    raise MyoDexError(f"TCDM trajectory {path}: object_translation {position.shape} and object_orientation {orientation.shape}; expected (F, 3) and (F, 4), F >= 2")
  length, data_substeps = int(raw["length"]), int(raw["DATA_SUBSTEPS"])
  if data_substeps != 1:
    raise MyoDexError(f"TCDM trajectory {path} has DATA_SUBSTEPS {data_substeps}; the environment steps one frame per control step")
  if not 2 <= length <= nframe:
    raise MyoDexError(f"TCDM trajectory {path} has length {length}; expected 2 to its {nframe} frames")
  s_0 = raw["s_0"][()]
  starts = {}
  for key in START_KEYS:
    if not isinstance(s_0, dict) or key not in s_0:
      raise MyoDexError(f"TCDM trajectory {path}: s_0 lacks the start state {key!r}")
    qpos, qvel = (np.asarray(s_0[key][k], dtype=np.float64) for k in ("position", "velocity"))
    starts[key] = (qpos, qvel)
  norm = np.linalg.norm(orientation, axis=-1, keepdims=True)
  if not (np.all(np.isfinite(position)) and np.all(np.isfinite(orientation)) and np.all(norm > 0)):
    raise MyoDexError(f"TCDM trajectory {path}: the object's targets hold non-finite values or zero quaternions")
  return Trajectory(object=np.concatenate([position, orientation / norm], -1), length=length, substeps=int(raw["SIM_SUBSTEPS"]), starts=starts)
