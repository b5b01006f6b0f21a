"""Adroit scenes: TCDM's table, the Adroit hand with its 30 position servos and one task's object, on MuJoCo 4.0.

TCDM composes its scenes with dm_control's `mjcf.attach`; this module composes the same vendored XMLs
(`assets/tcdm/`, TCDM d9bf981) with MuJoCo's own `MjSpec.attach`, without dm_control:

- `environments/table.xml`: the table, floor, lights and cameras; its options (timestep 0.004 s, 20 solver and
  20 noslip iterations) are the scene's;
- `robots/adroit/base.xml` attached under the prefix `adroit/`, with the 30 actuators of
  `robots/adroit/actuators.xml` added to it, as TCDM's `Adroit(limp=False)` copies them;
- the object's XML attached under its model's name (`airplane/`), its body placed where TCDM's object models put
  it: (0, 0, 0.2) unrotated, so that its slides' zero is 0.2 m above the table.

Two tasks are set up as TCDM's `door.open` and `hammer.strike` do: the door's frame is moved to
(-0.1496, 0.2436, 0.3813), and the DAPG hammer keeps its own placement beside a nail board, with a timestep of
0.002 s. TCDM sets those placements on the compiled model; here the spec holds them, so the compiler derives
every quantity from them (and normalises the nail's quaternion).

The object meshes are not vendored: TCDM's come from object_sim at 87cd8dd, byte-identical to
`simhive/object_sim/` of the MyoSuite 2.12.2 wheel the project caches. Each is checked against the sha256 of
`assets/tcdm/manifest.json` when its scene is first built.

Compiled, an object task has nq = nv = 36 (30 robot joints, then the object's six) and nu = 30; door-open has
nq 32 (door hinge and latch) and hammer-strike nq 37 (the hammer's six and the nail's slide).
"""

from __future__ import annotations

import copy
import functools
import json
import os
from dataclasses import dataclass
from pathlib import Path

import mujoco

from myodex_warp.errors import MyoDexError
from myodex_warp.sim import assets
from myodex_warp.tasks import registry

ASSETS_DIR = assets.PROJECT_ROOT / "assets" / "tcdm"
TRAJECTORY_DIR = ASSETS_DIR / "trajectories"
ROBOT_PREFIX = "adroit/"
_OBJECT_MESHES = "meshes/objects/"


@dataclass(frozen=True)
class _Placed:
  """An object model of a scene: its XML under ASSETS_DIR and where its root body goes."""

  xml: str
  pos: tuple[float, ...] = (0.0, 0.0, 0.2)
  quat: tuple[float, ...] = (1.0, 0.0, 0.0, 0.0)


# The object models of the scenes that are not one object of objects/<object>.xml at TCDM's default placement.
_SCENES = {
  "door": (_Placed("objects/door.xml", pos=(-0.149568, 0.243598, 0.381253)),),
  "dapghammer": (
    _Placed("objects/dapg_hammer.xml", pos=(0.0, -0.2, 0.035), quat=(0.707388, 0.706825, 0.0, 0.0)),
    _Placed("objects/nail.xml", pos=(0.05, 0.0, 0.23002825), quat=(0.584, 0.583, -0.399, -0.399)),
  ),
}
_TARGET_BODY = {"door": "door/object", "dapghammer": "dapghammer/mid_point"}
_TIMESTEP = {"dapghammer": 0.002}
"""TCDM halves the timestep of the hammer's scene "for accurate collision detection"."""


def objects() -> tuple[str, ...]:
  """The objects of the Adroit tasks, in the registry's order."""
  return registry.objects(registry.all_tasks("adroit"))


def target_body(obj: str) -> str:
  """The body whose COM and orientation the targets of `obj`'s tasks describe (TCDM's `object_name`)."""
  return _TARGET_BODY.get(obj, f"{obj}/object")


def trajectory_path(reference: str) -> Path:
  return TRAJECTORY_DIR / reference


def _check_object(obj: str) -> None:
  if obj not in objects():
    raise MyoDexError(f"unknown Adroit object {obj!r}; accepted: {', '.join(sorted(objects()))}")


@functools.cache
def _mesh_sha256() -> dict[str, str]:
  return json.loads((ASSETS_DIR / "manifest.json").read_text())["object_meshes"]


def _object_mesh(relative: str, cache: str | None) -> str:
  """The cached object_sim mesh `relative` (`airplane/contact0.stl`), checked against TCDM's sha256."""
  path = assets.myosuite_dir(cache) / "simhive" / "object_sim" / relative
  expected = _mesh_sha256().get(relative)
  if expected is None:
    raise MyoDexError(f"object mesh {relative} is not one of TCDM's (assets/tcdm/manifest.json lists them)")
  if not path.is_file() or assets.sha256_of(path) != expected:
    raise MyoDexError(f"object mesh {path} is missing or differs from TCDM's (object_sim 87cd8dd); delete the asset cache entry and fetch again")
  return str(path)


def _load_spec(xml: str, cache: str | None) -> mujoco.MjSpec:
  """An XML under ASSETS_DIR parsed, its files made absolute (an attached spec resolves its files against the
  scene's directory, not its own) and its object meshes taken from the cache."""
  path = ASSETS_DIR / xml
  spec = mujoco.MjSpec.from_file(str(path))
  for mesh in spec.meshes:
    relative = mesh.file.replace(os.sep, "/")
    if _OBJECT_MESHES in relative:
      mesh.file = _object_mesh(relative.split(_OBJECT_MESHES, 1)[1], cache)
    else:
      mesh.file = str((path.parent / spec.meshdir / mesh.file).resolve())
  for texture in spec.textures:
    if texture.file:
      texture.file = str((path.parent / spec.texturedir / texture.file).resolve())
  return spec


def _robot_spec(cache: str | None) -> mujoco.MjSpec:
  """The Adroit of base.xml with the position servos of actuators.xml, field for field as TCDM copies them."""
  robot = _load_spec("robots/adroit/base.xml", cache)
  for servo in _load_spec("robots/adroit/actuators.xml", cache).actuators:
    added = robot.add_actuator()
    for field in ("name", "target", "trntype", "dyntype", "gaintype", "biastype", "gainprm", "biasprm", "ctrllimited", "ctrlrange", "forcelimited", "forcerange"):
      setattr(added, field, getattr(servo, field))
  return robot


def scene_spec(obj: str, cache: str | os.PathLike | None = None) -> mujoco.MjSpec:
  """The uncompiled scene of the Adroit tasks of object `obj` (see the module docstring)."""
  _check_object(obj)
  cache = str(cache) if cache else None
  scene = _load_spec("environments/table.xml", cache)
  scene.modelname = f"Adroit {obj}"
  scene.attach(_robot_spec(cache), prefix=ROBOT_PREFIX, frame=scene.worldbody.add_frame())
  for placed in _SCENES.get(obj, (_Placed(f"objects/{obj}.xml"),)):
    spec = _load_spec(placed.xml, cache)
    root = spec.worldbody.first_body()
    root.pos, root.quat = list(placed.pos), list(placed.quat)
    scene.attach(spec, prefix=f"{spec.modelname}/", frame=scene.worldbody.add_frame())
  scene.option.timestep = _TIMESTEP.get(obj, scene.option.timestep)
  return scene


@functools.cache
def _compile(obj: str, cache: str | None) -> mujoco.MjModel:
  return scene_spec(obj, cache).compile()


def compile_scene(obj: str, cache: str | os.PathLike | None = None) -> mujoco.MjModel:
  """A fresh copy of the compiled scene of `obj` (compiled once per process and object)."""
  return copy.copy(_compile(obj, str(cache) if cache else None))
