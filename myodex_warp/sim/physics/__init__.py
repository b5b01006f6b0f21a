"""Physics backends: the batched state the task terms read (`interface`), and one control step of physics.

  config.py     PhysicsCfg and the checks of its settings and of the device
  interface.py  the tensors every backend exposes, and `Overflow`, its report of the buffers
  warp.py       WarpPhysics: MuJoCo Warp on CUDA (one captured CUDA graph a control step) or Warp's CPU device
  mujoco_c.py   MujocoPhysics: MuJoCo C on every CPU core
  grouped.py    GroupedPhysics: groups of worlds with different model options on MuJoCo Warp, as one

`make_physics` picks the backend that `PhysicsCfg.backend` asks for, and the groups the settings need. The
backends know models, worlds and buffers only; what a robot or task adds (its muscles, its objects' contact
settings) comes in through the model and `PhysicsCfg`.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from myodex_warp.sim.mixed import MixedModel
from myodex_warp.sim.physics.config import (
  CCD_BLOCK_DIMS,
  PhysicsCfg,
  check_ccd_block_dim,
  check_device,
  check_multiccd_objects,
  resolve_backend,
)
from myodex_warp.sim.physics.grouped import GROUP_NAMES, GroupedPhysics
from myodex_warp.sim.physics.interface import TENSORS, Overflow
from myodex_warp.sim.physics.mujoco_c import MujocoPhysics
from myodex_warp.sim.physics.warp import WarpPhysics

__all__ = [
  "CCD_BLOCK_DIMS",
  "GROUP_NAMES",
  "TENSORS",
  "GroupedPhysics",
  "MujocoPhysics",
  "Overflow",
  "PhysicsCfg",
  "WarpPhysics",
  "check_ccd_block_dim",
  "check_device",
  "check_multiccd_objects",
  "make_physics",
  "resolve_backend",
]


def make_physics(mixed: MixedModel, device: str, cfg: PhysicsCfg) -> WarpPhysics | MujocoPhysics | GroupedPhysics:
  """The physics backend that `cfg.backend` selects for `device` (see `resolve_backend`).

  On MuJoCo Warp with `multiccd` off, the worlds of `cfg.multiccd_objects` step as a group of their own when the
  batch also holds other objects (`GroupedPhysics`). The worlds with several contacts per pair, those or every
  world with `multiccd` on, get `cfg.multiccd_njmax` constraint rows where it is set.
  """
  backend = resolve_backend(cfg.backend, device)
  if backend == "mujoco":
    return MujocoPhysics(mixed, device, cfg)
  check_multiccd_objects(cfg)
  keep = np.array([cfg.several_contacts(mixed.objects[o]) for o in mixed.world_object], dtype=bool)
  one = dataclasses.replace(cfg, multiccd_objects=(), multiccd_njmax=None)
  if not keep.any():
    return WarpPhysics(mixed, device, one)
  several = dataclasses.replace(one, multiccd=True, njmax=cfg.rows(several=True))
  # Named in overflow messages, so that they say which worlds overflowed and which option sizes their rows.
  kept = {"label": "" if cfg.multiccd else "of " + ", ".join(cfg.multiccd_objects)}
  kept["njmax_option"] = cfg.rows_option(several=True)
  if keep.all():
    return WarpPhysics(mixed, device, several, **kept)
  return GroupedPhysics(
    mixed,
    device,
    {
      GROUP_NAMES[False]: (np.flatnonzero(~keep), one, {"label": "with one contact per pair"}),
      GROUP_NAMES[True]: (np.flatnonzero(keep), several, kept),
    },
  )
