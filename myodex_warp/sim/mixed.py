"""A mixed-task model: one MuJoCo Warp model whose worlds each hold a different object of one task family.

Small batches waste the GPU (SPEC §6), so a multi-task batch is one model, not a model per object. MuJoCo Warp
supports per-world meshes: `geom_dataid` and the inertia fields carry a leading world dimension, and a mesh geom
whose `geom_dataid` is -1 is absent from that world.

The mixed MjModel is the scene of the first object whose object body also holds every other object's geoms
(visual mesh and convex pieces, meshes renamed `<object>/<mesh>`). A world holding object o keeps o's geoms and
drops the others (`geom_dataid` -1), and takes the object body's mass and inertia and the inverse weights of the
object joints from o's own compiled scene. Each world is then the single-object model of its task: no quantity
is recomputed, and `set_const` is not needed.

Every object keeps geoms of its own rather than sharing padded slots: MuJoCo builds the convex hulls that
collision needs only for meshes that a colliding geom uses, so a mesh reachable only through a per-world
`geom_dataid` would have none.

The scenes come from the family's builder (`scene.BUILDERS`): MyoDM's MyoHand scenes or TCDM's Adroit scenes.
Their objects must share the scene's layout (the same joints, actuators and bodies), which every object task
of a family does; Adroit's door-open and hammer-strike, whose targets are parts of articulated models, each
take a batch of their own.
"""

from __future__ import annotations

import copy
import dataclasses
import os
from collections.abc import Sequence
from dataclasses import dataclass

import mujoco
import numpy as np

from myodex_warp.errors import MyoDexError
from myodex_warp.sim import scene as scene_lib
from myodex_warp.sim.mount import MountCfg
from myodex_warp.sim.robots import get_robot
from myodex_warp.tasks import registry

OBJECT_BODY = "object"
# Per-world fields taken whole from each object's own scene.
_INERTIA_FIELDS = (
  "body_ipos",
  "body_iquat",
  "body_mass",
  "body_subtreemass",
  "body_inertia",
  "body_invweight0",
  "dof_invweight0",
)
_GEOM_ATTRS = (
  "type",
  "contype",
  "conaffinity",
  "condim",
  "group",
  "priority",
  "friction",
  "margin",
  "gap",
  "solref",
  "solimp",
  "solmix",
  "density",
  "rgba",
  "pos",
  "quat",
)


@dataclass
class MixedModel:
  """The host side of a mixed model.

  Attributes:
    model: the mixed MjModel (its own object inertia is that of objects[0]).
    objects: the distinct objects, in the order of `world_object` indices.
    singles: each object's own compiled scene, the reference the worlds must match.
    object_geoms: per object, the ids in `model` of its geoms (visual mesh first).
    world_object: (nworld,) index into `objects` of the object each world holds.
    fields: per-world values (nworld, ...) of the batched MuJoCo Warp fields (two copies of the one row of a
      `world_subset` of one world).
    bias_dofs: the degrees of freedom (the first ones) whose bias force the physics cancels at the start of
      every control step, `qfrc_applied = qfrc_bias` (the robot's `bias_compensation`; 0 for none).
  """

  model: mujoco.MjModel
  objects: tuple[str, ...]
  singles: tuple[mujoco.MjModel, ...]
  object_geoms: tuple[np.ndarray, ...]
  world_object: np.ndarray
  fields: dict[str, np.ndarray]
  bias_dofs: int = 0

  @property
  def nworld(self) -> int:
    return int(self.world_object.shape[0])

  @property
  def object_body(self) -> int:
    return self.model.body(OBJECT_BODY).id


def _object_meshes(spec: mujoco.MjSpec, obj: str) -> list[mujoco.MjsMesh]:
  return [m for m in spec.meshes if f"object_sim/{obj}/" in m.file.replace(os.sep, "/")]


def _mesh_name(obj: str, name: str) -> str:
  """A mesh's name in the mixed model: `<object>/<mesh>`, unless its scene prefixed it with the object already."""
  return name if name.startswith(f"{obj}/") else f"{obj}/{name}"


def build_spec(
  objects: tuple[str, ...], cache: str | os.PathLike | None = None, family: str = "myodm", mount: MountCfg = MountCfg()
) -> mujoco.MjSpec:
  """The mixed scene's MjSpec: objects[0]'s scene (of `family`, with the arm mount `mount`) whose object body holds
  every object's geoms."""
  builder = scene_lib.BUILDERS[family]
  specs = {o: builder.spec(o, cache, mount) for o in objects}
  base_obj = objects[0]
  spec = specs[base_obj]
  mesh_dir = builder.directory(cache)
  body = spec.body(builder.object_body(base_obj))
  # Mesh names repeat between objects (every object has "contact0"), so each object's meshes are renamed
  # "<object>/<mesh>"; added meshes get absolute paths, which MuJoCo does not prefix with meshdir.
  for mesh in _object_meshes(spec, base_obj):
    old, mesh.name = mesh.name, _mesh_name(base_obj, mesh.name)
    for geom in body.geoms:
      if geom.meshname == old:
        geom.meshname = mesh.name
  for obj in objects[1:]:
    other = specs[obj]
    for mesh in _object_meshes(other, obj):
      added = spec.add_mesh()
      added.name = _mesh_name(obj, mesh.name)
      added.file = str((mesh_dir / other.meshdir / mesh.file).resolve())
      added.scale = mesh.scale
    for geom in other.body(builder.object_body(obj)).geoms:
      added = body.add_geom()
      for attr in _GEOM_ATTRS:
        setattr(added, attr, getattr(geom, attr))
      added.name = geom.name
      added.meshname = _mesh_name(obj, geom.meshname)
  body.name = OBJECT_BODY
  return spec


def _check_layout(objects: tuple[str, ...], singles: tuple[mujoco.MjModel, ...]) -> None:
  """Raises MyoDexError unless every object's scene has the first one's joints, actuators and bodies."""
  def layout(m: mujoco.MjModel) -> tuple[int, ...]:
    return (m.nq, m.nv, m.nu, m.na, m.nbody)

  other = [o for o, m in zip(objects, singles) if layout(m) != layout(singles[0])]
  if other:
    shown = ", ".join(f"{o} (nq {m.nq}, nbody {m.nbody})" for o, m in zip(objects, singles) if o == objects[0] or o in other)
    raise MyoDexError(f"the objects' scenes differ in layout ({shown}); a batch mixes tasks whose scenes share one, so run these tasks in batches of their own")


def build_mixed(
  objects: tuple[str, ...],
  world_object: np.ndarray,
  cache: str | os.PathLike | None = None,
  family: str = "myodm",
  mount: MountCfg = MountCfg(),
) -> MixedModel:
  """Builds the mixed model for `objects` of `family`'s scenes with the arm mount `mount`, world w holding
  objects[world_object[w]]."""
  objects = tuple(objects)
  world_object = np.asarray(world_object, dtype=np.int64)
  if world_object.ndim != 1 or world_object.size == 0 or world_object.min() < 0 or world_object.max() >= len(objects):
    raise ValueError(f"world_object must index the {len(objects)} objects, got {world_object}")
  if world_object.size == 1:
    # MuJoCo Warp drops absent meshes only when geom_dataid has more than one row, so one world is built
    # from its own object alone.
    objects, world_object = (objects[world_object[0]],), np.zeros(1, dtype=np.int64)
  builder = scene_lib.BUILDERS[family]
  singles = tuple(builder.compile(o, cache, mount) for o in objects)
  _check_layout(objects, singles)
  mjm = build_spec(objects, cache, family, mount).compile()
  builder.finish(mjm)
  object_geoms = tuple(
    np.array([mjm.geom(single.geom(int(g)).name).id for g in scene_lib.object_geoms(single, single.body(builder.object_body(o)).id)])
    for o, single in zip(objects, singles)
  )
  all_object_geoms = scene_lib.object_geoms(mjm, mjm.body(OBJECT_BODY).id)
  dataid = np.tile(mjm.geom_dataid, (len(objects), 1))
  for row, geoms in zip(dataid, object_geoms):
    row[np.setdiff1d(all_object_geoms, geoms)] = -1
  fields = {"geom_dataid": dataid[world_object]}
  for field in _INERTIA_FIELDS:
    values = np.stack([np.asarray(getattr(single, field)) for single in singles])
    if np.any(values != values[:1]):
      fields[field] = values[world_object]
  robot = get_robot(registry.all_tasks(family)[0].robot)
  bias_dofs = robot.nrobot if robot.bias_compensation else 0
  return MixedModel(
    model=mjm, objects=objects, singles=singles, object_geoms=object_geoms, world_object=world_object, fields=fields, bias_dofs=bias_dofs
  )


def build_for_worlds(scenes: Sequence[scene_lib.TaskScene], world_task: np.ndarray, cache: str | os.PathLike | None = None) -> MixedModel:
  """The mixed model of a batch whose world w holds the task of `scenes[world_task[w]]` (tasks of one family and
  one arm mount, which the mixed model takes)."""
  mounts = {s.mount for s in scenes}
  if len(mounts) > 1:
    raise MyoDexError(f"the scenes of one batch were loaded with different arm mounts ({sorted(map(str, mounts))}); load them with one")
  (mount,) = mounts
  family = registry.family_of(s.task for s in scenes)
  objects = registry.objects(s.task for s in scenes)
  world_object = np.array([objects.index(scenes[t].task.object) for t in world_task])
  return build_mixed(objects, world_object, cache, family, mount)


def set_options(model: mujoco.MjModel, ccd_iterations: int | None = None, multiccd: bool = True) -> None:
  """Overrides `model.opt` in place: `opt.ccd_iterations` when given, and `mjDSBL_MULTICCD` when `multiccd` is off.

  Callers pass a copy, so that the mixed model's reference scenes stay as MyoSuite defines them.
  """
  if ccd_iterations is not None:
    model.opt.ccd_iterations = ccd_iterations
  if not multiccd:
    model.opt.disableflags |= mujoco.mjtDisableBit.mjDSBL_MULTICCD


def several_contacts(obj: str, multiccd: bool, multiccd_objects: Sequence[str]) -> bool:
  """Whether the worlds of object `obj` step with several contacts per convex pair: every object's with
  `multiccd` on, those of `multiccd_objects` with it off (`PhysicsCfg.several_contacts` asks this)."""
  return multiccd or obj in multiccd_objects


def world_models(
  mixed: MixedModel, ccd_iterations: int | None = None, multiccd: bool = True, multiccd_objects: Sequence[str] = ()
) -> list[mujoco.MjModel]:
  """Each world's own single-object MjModel, (nworld,), for MuJoCo C: one copy per object, shared by its worlds.

  The copies carry the options of `set_options`; the objects of `multiccd_objects` keep several contacts per
  convex pair even with `multiccd` off. The mixed model's reference scenes stay unchanged.
  """
  models = [copy.copy(single) for single in mixed.singles]
  for obj, model in zip(mixed.objects, models):
    set_options(model, ccd_iterations, several_contacts(obj, multiccd, multiccd_objects))
  return [models[o] for o in mixed.world_object]


def world_subset(mixed: MixedModel, worlds: np.ndarray) -> MixedModel:
  """The mixed model of the worlds `worlds` (k,) of `mixed`, in that order: the same MjModel, their rows of the fields.

  MuJoCo Warp drops a world's absent meshes only when `geom_dataid` has more than one row, so the fields of a
  single world keep a second copy of its row; MuJoCo Warp reads row `worldid % rows`, which is the first.
  """
  worlds = np.asarray(worlds, dtype=np.int64)
  rows = worlds if worlds.size > 1 else np.repeat(worlds, 2)
  return dataclasses.replace(mixed, world_object=mixed.world_object[worlds], fields={k: v[rows] for k, v in mixed.fields.items()})


def put_mixed(mixed: MixedModel, device=None):
  """Copies a mixed model to the device as a MuJoCo Warp Model with per-world fields."""
  import mujoco_warp as mjw
  import warp as wp

  with wp.ScopedDevice(device):
    m = mjw.put_model(mixed.model, batch_sizes={f: len(v) for f, v in mixed.fields.items()})
    for field, values in mixed.fields.items():
      current = getattr(m, field)
      setattr(m, field, wp.array(values.astype(_np_dtype(current)), dtype=current.dtype))
  return m


def _np_dtype(array) -> type:
  import warp as wp

  scalar = getattr(array.dtype, "_wp_scalar_type_", array.dtype)
  return wp.dtype_to_numpy(scalar)
