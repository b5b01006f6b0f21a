"""Physics steps without the MuJoCo Warp kernels whose work a step of the model never uses.

MuJoCo Warp runs every stage of `mj_step` whatever the model holds. Two stages do work that MyoHand's steps
never use, and together they were 4.7 % of a physics step's GPU time at 8192 worlds on an H100
(docs/performance.md, kernel profile):

- **Tendon wrap points** (4.0 %). `mujoco_warp.tendon` ends with `_spatial_tendon_wrap`: one thread per world
  walks every spatial tendon's path and writes the points it passes through (`d.wrap_xpos`, `d.wrap_obj`,
  `d.ten_wrapadr`, `d.ten_wrapnum`), as MuJoCo C does for its renderer. Tendon lengths and moments come from the
  kernels before it. In MuJoCo Warp 4.0.0 only `rne_postconstraint` reads the points, which a step runs for
  acceleration and force sensors or `opt.run_rne_postconstraint`; the USD export draws from MuJoCo C.
- **Tendon armature** (0.7 %). `smooth.tendon_armature` adds each tendon's armature to the mass matrix and
  `smooth.tendon_bias` its bias force; each kernel thread returns at once where the armature (the tendon's
  plus that of an actuator driving it) is zero, which it is for every MyoHand tendon. Skipped, they write the
  same nothing.

`unused_kernels(m)` says which of them a model may skip, and `skipping(stand_ins)` swaps MuJoCo Warp's
functions for stand-ins that do nothing, for the steps run or captured in its block. Every field but the wrap
points is then what the whole step computes, to the last bit on Warp's CPU device
(`tests/test_physics_parity.py`); the wrap points keep the zeros that `mujoco_warp.tendon` writes before its
last kernel.

This replaces private functions of MuJoCo Warp, which is why mujoco-warp is pinned exactly in pyproject.toml; a
changed kernel signature fails at the first launch, in the tests. The swap holds for the whole process while
the block runs, so physics stepped by other threads meanwhile skips the same work.
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator

import warp as wp
from mujoco_warp._src import smooth


@wp.kernel
def _skip_wrap_points(
  # Model:
  ntendon: int,
  tendon_type: wp.array[int],
  tendon_adr: wp.array[int],
  tendon_num: wp.array[int],
  wrap_type: wp.array[int],
  wrap_objid: wp.array[int],
  # Data in:
  site_xpos_in: wp.array2d[wp.vec3],
  # In:
  wrap_geom_xpos_in: wp.array2d[wp.spatial_vector],
  # Data out:
  ten_wrapadr_out: wp.array2d[int],
  ten_wrapnum_out: wp.array2d[int],
  wrap_obj_out: wp.array2d[wp.vec2i],
  wrap_xpos_out: wp.array2d[wp.spatial_vector],
):
  # The signature of `_spatial_tendon_wrap`, so that `mujoco_warp.tendon` launches this kernel in its place.
  pass


def _skip_tendon_armature(m, d) -> None:
  """Stands in for `smooth.tendon_armature` where no tendon has armature: it would add nothing to `d.M`."""


def _skip_tendon_bias(m, d, qfrc) -> None:
  """Stands in for `smooth.tendon_bias` where no tendon has armature: it would add nothing to `qfrc`."""


def unused_kernels(m) -> dict[str, object]:
  """The functions of `mujoco_warp._src.smooth` that a step of MuJoCo Warp model `m` may skip, with stand-ins."""
  stand_ins = {}
  if not (m.opt.run_rne_postconstraint or m.sensor_rne_postconstraint):
    stand_ins["_spatial_tendon_wrap"] = _skip_wrap_points
  if not (m.tendon_armature.numpy().any() or m.actuator_armature.numpy().any()):
    stand_ins["tendon_armature"] = _skip_tendon_armature
    stand_ins["tendon_bias"] = _skip_tendon_bias
  return stand_ins


@contextlib.contextmanager
def skipping(stand_ins: dict[str, object]) -> Iterator[None]:
  """Within the block, `mujoco_warp.step` and `mujoco_warp.forward` call the stand-ins of `unused_kernels`."""
  computed = {name: getattr(smooth, name) for name in stand_ins}
  try:
    for name, stand_in in stand_ins.items():
      setattr(smooth, name, stand_in)
    yield
  finally:
    for name, function in computed.items():
      setattr(smooth, name, function)
