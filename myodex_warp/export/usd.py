"""Rollouts as USD stages: MyoHand geoms, muscle paths coloured by activation, and the target object as a ghost.

The stage is written directly with `pxr` (usd-core). MuJoCo's own `mujoco.usd` exporter is far too slow for
rollouts and names tendon prims unstably (SPEC §7); this module recomputes the kinematics of every recorded
frame with MuJoCo C and writes only what changes per frame as time samples:

  /World                              Xform, Z up, 1 unit = 1 m, time code = control step
  /World/env_<k>                      Xform translated by k * world_spacing along x
  /World/env_<k>/hand/<geom>          hand, arm mount, table and floor geoms (transform time-sampled)
  /World/env_<k>/object/<geom>        geoms of the object body (transform time-sampled)
  /World/env_<k>/muscles/<tendon>     BasisCurves through the tendon's wrap points, coloured by activation
  /World/env_<k>/target               Xform at the target object pose, holding a translucent copy of the object
  /Prototypes/<mesh>                  class prims holding each distinct mesh once; geoms reference them

Prim names are MuJoCo names made valid USD identifiers (unnamed geoms and tendons become `geom_<id>` and
`tendon_<id>`), so the same geom has the same path in every export.
"""

from __future__ import annotations

import hashlib
import math
import re
import time
from dataclasses import dataclass, field
from pathlib import Path

import mujoco
import numpy as np
from pxr import Gf, Sdf, Usd, UsdGeom, Vt

from myodex_warp.errors import MyoDexError
from myodex_warp.export.geometry import GHOST_COLOR, GHOST_OPACITY, geom_rgba, ghost_body_pose, quat_to_mat, visible_geoms

EXTENSIONS = (".usd", ".usda", ".usdc")
TENDON_WIDTH = 0.004
"""Muscle path width in metres."""
ACT_COLOR_LOW = (0.1, 0.2, 0.8)
ACT_COLOR_HIGH = (0.9, 0.1, 0.1)
"""Muscle colour at activation 0 and 1; activations in between are interpolated linearly."""
PLANE_HALF_SIZE = 10.0
"""Half-size in metres drawn for a plane whose MuJoCo size is 0 (infinite)."""
_PULLEY = -2
"""`wrap_obj` value MuJoCo writes for a pulley: its wrap point is a zero placeholder that splits the path."""


@dataclass
class UsdRollout:
  """Recorded worlds to export; every array is indexed by frame (control step) first, then world."""

  models: list[mujoco.MjModel]
  """One model per exported world; worlds may hold different tasks but share nq and na."""
  qpos: np.ndarray
  """Joint positions, (nframe, nworld, nq)."""
  act: np.ndarray
  """Muscle activations in [0, 1], (nframe, nworld, na)."""
  target_pos: np.ndarray | None
  """Target object COM position, (nframe, nworld, 3), or None for no ghost."""
  target_quat: np.ndarray | None
  """Target object orientation (w, x, y, z), (nframe, nworld, 4), or None for no ghost."""
  object_body: list[int]
  """Per world, the id of the object body."""
  fps: float = 50.0
  """Frames per second: the control rate (one frame per 0.02 s control step)."""
  metadata: dict = field(default_factory=dict)
  """Task names, policy, success and the like, written as the stage's customLayerData."""
  world_spacing: float = 1.0
  """Metres between worlds laid out side by side along x."""


def export_usd(rollout: UsdRollout, path: str | Path) -> dict:
  """Writes `rollout` to `path` (.usd or .usdc: binary crate, .usda: text).

  Returns {"frames": nframe, "worlds": nworld, "write_seconds": wall time of the whole export}.
  """
  start = time.perf_counter()
  path = Path(path)
  if path.suffix.lower() not in EXTENSIONS:
    raise MyoDexError(f"USD file {str(path)!r} has extension {path.suffix!r}; accepted: {', '.join(EXTENSIONS)}")
  nframe, nworld = _validate(rollout)

  # The stage is built in memory and exported at the end: that picks the file format from the extension and
  # avoids clashing with a layer of the same name already open in this process.
  stage = Usd.Stage.CreateInMemory()
  UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.z)
  UsdGeom.SetStageMetersPerUnit(stage, 1.0)
  stage.SetStartTimeCode(0)
  stage.SetEndTimeCode(nframe - 1)
  stage.SetTimeCodesPerSecond(rollout.fps)
  stage.SetFramesPerSecond(rollout.fps)
  stage.SetDefaultPrim(UsdGeom.Xform.Define(stage, "/World").GetPrim())
  stage.GetRootLayer().customLayerData = _layer_data(rollout.metadata)
  prototypes = _Prototypes(stage)
  for k in range(nworld):
    _write_world(stage, prototypes, rollout, k)
  stage.GetRootLayer().Export(str(path))
  return {"frames": nframe, "worlds": nworld, "write_seconds": time.perf_counter() - start}


def _validate(rollout: UsdRollout) -> tuple[int, int]:
  """Checks the rollout's shapes against its models and returns (nframe, nworld)."""
  nworld = len(rollout.models)
  if nworld == 0:
    raise MyoDexError("USD export needs at least one world; got an empty list of models")
  qpos = np.asarray(rollout.qpos)
  if qpos.ndim != 3 or qpos.shape[0] < 1:
    raise MyoDexError(f"qpos has shape {qpos.shape}, expected (nframe, nworld, nq) with nframe >= 1")
  nframe = qpos.shape[0]
  for k, model in enumerate(rollout.models):
    _check_shape("qpos", qpos, (nframe, nworld, model.nq), f"world {k} has nq {model.nq}")
    _check_shape("act", rollout.act, (nframe, nworld, model.na), f"world {k} has na {model.na}")
  if len(rollout.object_body) != nworld:
    raise MyoDexError(f"object_body has {len(rollout.object_body)} entries, expected one per world ({nworld})")
  for k, (model, body) in enumerate(zip(rollout.models, rollout.object_body)):
    if not 0 < body < model.nbody:
      raise MyoDexError(f"object_body {body} of world {k} is not a body id; accepted: 1 to {model.nbody - 1}")
  if (rollout.target_pos is None) != (rollout.target_quat is None):
    raise MyoDexError("target_pos and target_quat must be given together (for the ghost) or both be None")
  if rollout.target_pos is not None:
    _check_shape("target_pos", rollout.target_pos, (nframe, nworld, 3), "(nframe, nworld, 3)")
    _check_shape("target_quat", rollout.target_quat, (nframe, nworld, 4), "(nframe, nworld, 4) as (w, x, y, z)")
  if not (math.isfinite(rollout.fps) and rollout.fps > 0):
    raise MyoDexError(f"fps {rollout.fps!r} is not a positive number of frames per second")
  if not math.isfinite(rollout.world_spacing):
    raise MyoDexError(f"world_spacing {rollout.world_spacing!r} is not a finite distance in metres")
  return nframe, nworld


def _check_shape(name: str, array: np.ndarray, shape: tuple[int, ...], why: str) -> None:
  if np.shape(array) != shape:
    raise MyoDexError(f"{name} has shape {np.shape(array)}, expected {shape} ({why})")


def _layer_data(metadata: dict) -> dict:
  """Metadata as a USD dictionary: strings, numbers, booleans, nested dicts and arrays of those."""
  return {str(key): _layer_value(value) for key, value in metadata.items()}


def _layer_value(value):
  if isinstance(value, dict):
    return _layer_data(value)
  if isinstance(value, str):
    return value
  if isinstance(value, (bool, np.bool_)):
    return bool(value)
  if isinstance(value, (int, np.integer)):
    return int(value)
  if isinstance(value, (float, np.floating)):
    return float(value)
  if isinstance(value, (list, tuple, np.ndarray)):
    items = list(value)
    if items and all(isinstance(v, (int, np.integer)) and not isinstance(v, (bool, np.bool_)) for v in items):
      return Vt.IntArray([int(v) for v in items])
    if items and all(isinstance(v, (int, float, np.integer, np.floating)) for v in items):
      return Vt.DoubleArray([float(v) for v in items])
    return Vt.StringArray([str(v) for v in items])
  return str(value)


def _identifier(name: str, fallback: str, taken: set[str]) -> str:
  """A valid USD prim name from a MuJoCo name, unique among `taken` (which it joins)."""
  ident = re.sub(r"[^A-Za-z0-9_]", "_", name) or fallback
  if ident[0].isdigit():
    ident = "_" + ident
  if ident in taken:
    ident = f"{ident}_{fallback}"
  taken.add(ident)
  return ident


def _vec3f(values) -> Gf.Vec3f:
  return Gf.Vec3f(*(float(v) for v in values))


def _usd_matrices(pos: np.ndarray, mat: np.ndarray) -> Vt.Matrix4dArray:
  """USD transforms of poses: pos (n, 3) and rotation matrices (n, 3, 3) in MuJoCo's column-vector convention.

  USD multiplies row vectors from the left (p' = p M), so its matrix holds the transposed rotation and the
  translation in the last row.
  """
  out = np.zeros((len(pos), 4, 4))
  out[:, :3, :3] = np.swapaxes(mat, -1, -2)
  out[:, 3, :3] = pos
  out[:, 3, 3] = 1.0
  return Vt.Matrix4dArray.FromNumpy(out)


def tendon_strands(points: np.ndarray, pulley: np.ndarray) -> tuple[np.ndarray, list[int]]:
  """Splits one tendon's wrap points (n, 3) into the polylines MuJoCo draws.

  A pulley (`wrap_obj` -2, flagged in pulley: (n,) bool) contributes a placeholder point that separates two
  branches; branches of fewer than two points draw nothing. Returns the kept points (m, 3) and the number of
  points of each polyline.
  """
  runs = np.split(np.arange(len(points)), np.flatnonzero(pulley))
  runs = [run[~pulley[run]] for run in runs]
  runs = [run for run in runs if len(run) >= 2]
  if not runs:
    return points[:0], []
  return points[np.concatenate(runs)], [len(run) for run in runs]


class _Prototypes:
  """Each distinct mesh written once under the class prim /Prototypes, found by the hash of its content.

  Worlds of different tasks share the MyoHand's meshes, and the ghost shares the object's: referencing one
  copy keeps the file small (the hand's meshes are about 100 k vertices).
  """

  def __init__(self, stage: Usd.Stage):
    self.stage = stage
    self.root = stage.CreateClassPrim("/Prototypes").GetPath()
    self.paths: dict[bytes, Sdf.Path] = {}
    self.names: set[str] = set()

  def path(self, model: mujoco.MjModel, mesh: int) -> Sdf.Path:
    vadr, vnum = model.mesh_vertadr[mesh], model.mesh_vertnum[mesh]
    fadr, fnum = model.mesh_faceadr[mesh], model.mesh_facenum[mesh]
    vert = np.ascontiguousarray(model.mesh_vert[vadr : vadr + vnum], dtype=np.float32)
    face = np.ascontiguousarray(model.mesh_face[fadr : fadr + fnum], dtype=np.int32)
    key = hashlib.blake2b(vert.tobytes() + face.tobytes(), digest_size=16).digest()
    if key not in self.paths:
      name = _identifier(model.mesh(mesh).name, f"mesh_{len(self.paths)}", self.names)
      usd_mesh = UsdGeom.Mesh.Define(self.stage, self.root.AppendChild(name))
      usd_mesh.CreatePointsAttr(Vt.Vec3fArray.FromNumpy(vert))
      usd_mesh.CreateFaceVertexCountsAttr(Vt.IntArray.FromNumpy(np.full(fnum, 3, dtype=np.int32)))
      usd_mesh.CreateFaceVertexIndicesAttr(Vt.IntArray.FromNumpy(face.ravel()))
      # MuJoCo meshes are polygonal surfaces; USD's default Catmull-Clark would smooth them away.
      usd_mesh.CreateSubdivisionSchemeAttr(UsdGeom.Tokens.none)
      usd_mesh.CreateExtentAttr(Vt.Vec3fArray([_vec3f(vert.min(axis=0)), _vec3f(vert.max(axis=0))]))
      self.paths[key] = usd_mesh.GetPath()
    return self.paths[key]


def _define_geom(stage: Usd.Stage, path: Sdf.Path, model: mujoco.MjModel, g: int, prototypes: _Prototypes):
  """Defines geom `g` at `path` in its own frame, with a transform op for its pose.

  Returns the gprim and its transform op's attribute. Boxes and ellipsoids are a cube and a sphere of half-size
  1 scaled by a static scale op placed after the transform, so the transform's translation stays the geom's
  position.
  """
  size = model.geom_size[g]
  kind = mujoco.mjtGeom(int(model.geom_type[g]))
  scale = None
  if kind == mujoco.mjtGeom.mjGEOM_MESH:
    gprim = UsdGeom.Mesh.Define(stage, path)
    gprim.GetPrim().GetReferences().AddInternalReference(prototypes.path(model, model.geom_dataid[g]))
  elif kind == mujoco.mjtGeom.mjGEOM_PLANE:
    sx, sy = (s if s > 0 else PLANE_HALF_SIZE for s in size[:2])
    gprim = UsdGeom.Mesh.Define(stage, path)
    gprim.CreatePointsAttr([(-sx, -sy, 0), (sx, -sy, 0), (sx, sy, 0), (-sx, sy, 0)])
    gprim.CreateFaceVertexCountsAttr([4])
    gprim.CreateFaceVertexIndicesAttr([0, 1, 2, 3])
    gprim.CreateSubdivisionSchemeAttr(UsdGeom.Tokens.none)
  elif kind == mujoco.mjtGeom.mjGEOM_SPHERE:
    gprim = UsdGeom.Sphere.Define(stage, path)
    gprim.CreateRadiusAttr(float(size[0]))
  elif kind == mujoco.mjtGeom.mjGEOM_ELLIPSOID:
    gprim = UsdGeom.Sphere.Define(stage, path)
    gprim.CreateRadiusAttr(1.0)
    scale = _vec3f(size)
  elif kind in (mujoco.mjtGeom.mjGEOM_CAPSULE, mujoco.mjtGeom.mjGEOM_CYLINDER):
    # MuJoCo's size[1] is the half-length of the cylindrical part, USD's height its full length; both along z.
    schema = UsdGeom.Capsule if kind == mujoco.mjtGeom.mjGEOM_CAPSULE else UsdGeom.Cylinder
    gprim = schema.Define(stage, path)
    gprim.CreateRadiusAttr(float(size[0]))
    gprim.CreateHeightAttr(2.0 * float(size[1]))
    gprim.CreateAxisAttr(UsdGeom.Tokens.z)
  elif kind == mujoco.mjtGeom.mjGEOM_BOX:
    gprim = UsdGeom.Cube.Define(stage, path)
    gprim.CreateSizeAttr(2.0)
    scale = _vec3f(size)
  else:
    accepted = "plane, sphere, capsule, ellipsoid, cylinder, box, mesh"
    raise MyoDexError(
      f"geom {model.geom(g).name or g!r} has type {kind.name}, which USD export does not draw; "
      f"accepted visible geom types: {accepted} (move it to group 3 or make it transparent to skip it)"
    )
  if kind != mujoco.mjtGeom.mjGEOM_MESH:
    gprim.CreateExtentAttr(UsdGeom.Boundable.ComputeExtentFromPlugins(gprim, Usd.TimeCode.Default()))
  rgba = geom_rgba(model, g)
  gprim.CreateDisplayColorPrimvar(UsdGeom.Tokens.constant).Set([_vec3f(rgba[:3])])
  if rgba[3] < 1:
    gprim.CreateDisplayOpacityPrimvar(UsdGeom.Tokens.constant).Set([float(rgba[3])])
  transform = gprim.AddTransformOp().GetAttr()
  if scale is not None:
    gprim.AddScaleOp().Set(scale)
  return gprim, transform


def _muscle_acts(model: mujoco.MjModel) -> dict[int, int]:
  """Maps each tendon driven by an actuator with activation state to that state's index in `act`."""
  acts = {}
  for a in range(model.nu):
    if model.actuator_trntype[a] == mujoco.mjtTrn.mjTRN_TENDON and model.actuator_actnum[a] > 0:
      # MuJoCo's force uses the actuator's last activation state (the only one, for muscles).
      acts[int(model.actuator_trnid[a, 0])] = int(model.actuator_actadr[a] + model.actuator_actnum[a] - 1)
  return acts


class _Muscles:
  """The BasisCurves of one world's spatial tendons and the time samples they take per frame."""

  def __init__(self, stage: Usd.Stage, model: mujoco.MjModel, scope: Sdf.Path):
    # Fixed tendons (joint wraps) have no path in space to draw.
    joint = mujoco.mjtWrap.mjWRAP_JOINT
    self.tendons = [t for t in range(model.ntendon) if model.wrap_type[model.tendon_adr[t]] != joint]
    acts = _muscle_acts(model)
    taken = set()
    self.paths = []
    self.colored = []
    """(index into self.tendons, act index) of the tendons coloured by activation."""
    for j, t in enumerate(self.tendons):
      name = _identifier(model.tendon(t).name, f"tendon_{t}", taken)
      curve = UsdGeom.BasisCurves.Define(stage, scope.AppendChild(name))
      curve.CreateTypeAttr(UsdGeom.Tokens.linear)
      curve.CreateWidthsAttr([TENDON_WIDTH])
      curve.SetWidthsInterpolation(UsdGeom.Tokens.constant)
      color = curve.CreateDisplayColorPrimvar(UsdGeom.Tokens.constant)
      if t in acts:
        self.colored.append((j, acts[t]))
      else:
        color.Set([_vec3f(model.tendon_rgba[t, :3])])
      attrs = (curve.CreatePointsAttr(), curve.CreateCurveVertexCountsAttr(), curve.CreateExtentAttr(), color.GetAttr())
      self.paths.append(tuple(attr.GetPath() for attr in attrs))
    self.last_counts = [None] * len(self.tendons)
    # Only tendons routed over a pulley have placeholder points to split their path at.
    wraps = [slice(model.tendon_adr[t], model.tendon_adr[t] + model.tendon_num[t]) for t in self.tendons]
    self.pulleys = [bool(np.any(model.wrap_type[w] == mujoco.mjtWrap.mjWRAP_PULLEY)) for w in wraps]
    self.color_low, self.color_high = np.array(ACT_COLOR_LOW), np.array(ACT_COLOR_HIGH)

  def write(self, layer: Sdf.Layer, data: mujoco.MjData, i: int, act: np.ndarray) -> None:
    """Writes frame i's wrap points from `data` (after mj_tendon) and colours from act: (na,)."""
    pulley = data.wrap_obj.reshape(-1) == _PULLEY
    # One extra NaN row keeps every index below valid; pulley placeholders become NaN so that fmin/fmax skip them.
    points = np.concatenate([data.wrap_xpos.reshape(-1, 3), np.full((1, 3), np.nan)]).astype(np.float32)
    points[:-1][pulley] = np.nan
    adr = data.ten_wrapadr[self.tendons]
    num = data.ten_wrapnum[self.tendons]
    # reduceat over the bounds [adr, adr + num) of every tendon; the odd entries span the gaps and are dropped.
    bounds = np.stack([adr, adr + num], axis=-1).ravel()
    half_width = TENDON_WIDTH / 2
    low = np.fmin.reduceat(points, bounds)[::2] - half_width
    high = np.fmax.reduceat(points, bounds)[::2] + half_width
    for j in range(len(self.tendons)):
      points_path, counts_path, extent_path, _ = self.paths[j]
      strand = points[adr[j] : adr[j] + num[j]]
      if self.pulleys[j]:
        strand, counts = tendon_strands(strand, pulley[adr[j] : adr[j] + num[j]])
      else:
        counts = [int(num[j])] if num[j] >= 2 else []
      layer.SetTimeSample(points_path, i, Vt.Vec3fArray.FromNumpy(strand))
      # USD holds a sample until the next one, so the topology is written only when a wrap comes or goes.
      if counts != self.last_counts[j]:
        layer.SetTimeSample(counts_path, i, Vt.IntArray(counts))
        self.last_counts[j] = counts
      if len(strand):
        layer.SetTimeSample(extent_path, i, Vt.Vec3fArray([Gf.Vec3f(*low[j].tolist()), Gf.Vec3f(*high[j].tolist())]))
    if self.colored:
      rows, index = zip(*self.colored)
      level = np.clip(act[list(index)], 0.0, 1.0)[:, None]
      colors = (self.color_low + level * (self.color_high - self.color_low)).astype(np.float32)
      for row, color in zip(rows, colors):
        layer.SetTimeSample(self.paths[row][3], i, Vt.Vec3fArray.FromNumpy(color[None]))


def _geom_matrices(data: mujoco.MjData, geoms: np.ndarray) -> Vt.Matrix4dArray:
  """USD transforms (len(geoms),) of geoms in the world frame, after mj_kinematics."""
  return _usd_matrices(data.geom_xpos[geoms], data.geom_xmat[geoms].reshape(-1, 3, 3))


def _write_world(stage: Usd.Stage, prototypes: _Prototypes, rollout: UsdRollout, k: int) -> None:
  """Defines world k's prims and writes its time samples."""
  model = rollout.models[k]
  body = rollout.object_body[k]
  env = UsdGeom.Xform.Define(stage, f"/World/env_{k}")
  env.AddTranslateOp().Set(Gf.Vec3d(k * rollout.world_spacing, 0.0, 0.0))
  for scope in ("hand", "object", "muscles"):
    UsdGeom.Scope.Define(stage, env.GetPath().AppendChild(scope))

  geoms = visible_geoms(model)
  taken = {"hand": set(), "object": set()}
  transforms = []
  for g in geoms:
    scope = "object" if model.geom_bodyid[g] == body else "hand"
    name = _identifier(model.geom(g).name, f"geom_{g}", taken[scope])
    transforms.append(_define_geom(stage, env.GetPath().AppendPath(f"{scope}/{name}"), model, g, prototypes)[1])
  muscles = _Muscles(stage, model, env.GetPath().AppendChild("muscles"))
  ghost = None
  if rollout.target_pos is not None:
    ghost = _define_ghost(stage, prototypes, model, body, env.GetPath())
    ghost_matrices = _ghost_matrices(model, body, rollout.target_pos[:, k], rollout.target_quat[:, k])

  # Geoms welded to the world (floor, table) never move: they get one default value instead of a sample a frame.
  data = mujoco.MjData(model)
  mujoco.mj_kinematics(model, data)
  moving = model.body_weldid[model.geom_bodyid[geoms]] != 0
  for g, matrix in zip(np.flatnonzero(~moving), _geom_matrices(data, geoms[~moving])):
    transforms[g].Set(matrix)
  moving_paths = [transforms[g].GetPath() for g in np.flatnonzero(moving)]

  layer = stage.GetRootLayer()
  # Time samples go straight into the layer inside one change block: several times faster than Usd.Attribute.Set.
  with Sdf.ChangeBlock():
    for i in range(rollout.qpos.shape[0]):
      data.qpos[:] = rollout.qpos[i, k]
      # Kinematics place the geoms and sites, comPos the dofs that tendon Jacobians need, tendon the wrap points;
      # collision detection (which mj_fwdPosition would add) changes none of them.
      mujoco.mj_kinematics(model, data)
      mujoco.mj_comPos(model, data)
      mujoco.mj_tendon(model, data)
      for attr_path, matrix in zip(moving_paths, _geom_matrices(data, geoms[moving])):
        layer.SetTimeSample(attr_path, i, matrix)
      muscles.write(layer, data, i, rollout.act[i, k])
      if ghost is not None:
        layer.SetTimeSample(ghost, i, ghost_matrices[i])


def _define_ghost(stage: Usd.Stage, prototypes: _Prototypes, model: mujoco.MjModel, body: int, env: Sdf.Path):
  """Defines the target ghost: the object body's visible geoms at their body-relative poses, translucent green.

  Returns the path of the ghost's time-sampled transform attribute (the object body's pose at the target).
  """
  target = UsdGeom.Xform.Define(stage, env.AppendChild("target"))
  transform = target.AddTransformOp().GetAttr().GetPath()
  taken = set()
  for g in visible_geoms(model):
    if model.geom_bodyid[g] != body:
      continue
    name = _identifier(model.geom(g).name, f"geom_{g}", taken)
    gprim, local = _define_geom(stage, target.GetPath().AppendChild(name), model, g, prototypes)
    local.Set(_usd_matrices(model.geom_pos[g][None], quat_to_mat(model.geom_quat[g])[None])[0])
    gprim.GetDisplayColorPrimvar().Set([_vec3f(GHOST_COLOR)])
    gprim.CreateDisplayOpacityPrimvar(UsdGeom.Tokens.constant).Set([GHOST_OPACITY])
  return transform


def _ghost_matrices(model: mujoco.MjModel, body: int, pos: np.ndarray, quat: np.ndarray) -> Vt.Matrix4dArray:
  """USD transforms of the object body frame (nframe,) that put its inertial frame at the target pose
  (`geometry.ghost_body_pose`); pos: (nframe, 3), quat: (nframe, 4) as (w, x, y, z)."""
  return _usd_matrices(*ghost_body_pose(model, body, pos, quat))
