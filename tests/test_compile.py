"""Parallel kernel compilation (`myodex_warp.sim.compile`): the trace finds exactly the module variants a step
loads, runs no kernel, and leaves the physics where it would be without it."""

import numpy as np
import pytest
import torch
from warp._src import context as wp_context

from myodex_warp.errors import MyoDexError
from myodex_warp.sim import compile as compile_lib
from myodex_warp.sim import mixed as mixed_lib
from myodex_warp.sim.physics import PhysicsCfg, WarpPhysics
from myodex_warp.sim.scene import load_task

TASKS = ("airplane-fly1", "cup-drink1")
STATE = ("qpos", "qvel", "act", "ctrl", "qacc_warmstart", "time", "qacc")


def _physics(compile_workers: int | None) -> tuple[WarpPhysics, list]:
  scenes = [load_task(t) for t in TASKS]
  mixed = mixed_lib.build_for_worlds(scenes, np.arange(len(scenes)))
  return WarpPhysics(mixed, "cpu", PhysicsCfg(backend="warp", compile_workers=compile_workers)), scenes


def _loaded_by(fn) -> set:
  """The (module, device, block_dim) variants that Warp's launches load while `fn()` runs."""
  used = set()
  load = wp_context.Module.load

  def recording_load(module, device, block_dim=None, *args, **kwargs):
    device = wp_context.runtime.get_device(device)
    used.add((module, device.alias, block_dim if block_dim is not None else module.options["block_dim"]))
    return load(module, device, block_dim, *args, **kwargs)

  wp_context.Module.load = recording_load
  try:
    fn()
  finally:
    wp_context.Module.load = load
  return used


def test_trace_records_exactly_the_variants_a_step_loads():
  physics, _ = _physics(compile_workers=1)
  traced = {}
  with compile_lib._recorded_launches(traced):
    physics._substeps()
  # The model has no equality constraints, flexes or sensors: their empty launches load nothing, so the trace
  # must not list them either.
  assert len(traced) > 40
  assert set(traced) == _loaded_by(physics.step)


def test_compiled_physics_starts_and_steps_as_without_it():
  compiled, scenes = _physics(compile_workers=2)
  lazy, _ = _physics(compile_workers=1)
  # The trace ran on compiled's fresh data: it must have left every state field as make_data did.
  for name in STATE:
    assert np.array_equal(getattr(compiled.d, name).numpy(), getattr(lazy.d, name).numpy()), name
  worlds = torch.ones(len(scenes), dtype=torch.bool)
  qpos = torch.tensor(np.stack([s.qpos_init for s in scenes]))
  rng = np.random.default_rng(0)
  for p in (compiled, lazy):
    p.set_state(worlds, qpos, torch.zeros_like(qpos))
  for _ in range(3):
    ctrl = torch.tensor(rng.uniform(0.0, 1.0, compiled.ctrl.shape))
    for p in (compiled, lazy):
      p.ctrl[:] = ctrl
      p.xipos.fill_(float("nan"))
      p.step()
  assert torch.isfinite(compiled.xipos).all()
  assert torch.equal(compiled.qpos, lazy.qpos) and torch.equal(compiled.act, lazy.act) and torch.equal(compiled.xipos, lazy.xipos)


@pytest.mark.parametrize("workers", [0, -2])
def test_compile_workers_must_be_positive(workers):
  with pytest.raises(MyoDexError, match=rf"compile_workers is {workers}; give at least 1, or None for one per CPU core"):
    _physics(compile_workers=workers)
