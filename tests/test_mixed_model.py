"""A mixed model's worlds against the single-object models of their own tasks (both on Warp's CPU device).

Before every control step each world of the mixed model is set to the state of its single-object twin, so
that each comparison measures one control step: contact order differs between a pooled multi-world batch and
a one-world batch, and float32 round-off would otherwise grow chaotically through the contacts.
"""

import numpy as np
import torch

from myodex_warp.sim import mixed as mixed_lib
from myodex_warp.sim.physics import PhysicsCfg, WarpPhysics
from myodex_warp.sim.scene import load_task, object_geoms

NAMES = ("airplane-fly1", "wineglass-drink2", "cup-drink1")
NSTEP = 20
# One control step of float32 physics summed in another order: tight where the dynamics are well conditioned,
# looser for the wineglass, whose stiff start inside the table amplifies round-off (see test_physics_parity).
QPOS_TOL = {"airplane-fly1": 2e-5, "cup-drink1": 2e-5, "wineglass-drink2": 1e-2}


def test_mixed_worlds_match_their_single_object_models():
  tasks = [load_task(n) for n in NAMES]
  objects = tuple(t.task.object for t in tasks)
  world_task = np.array([0, 1, 2, 1])
  mixed = mixed_lib.build_mixed(objects, world_task)
  # The object body holds every object's visual mesh and pieces: airplane 1 + 8, wineglass 1 + 34, cup 1 + 12.
  assert len(object_geoms(mixed.model, mixed.object_body)) == 57
  assert [len(g) for g in mixed.object_geoms] == [9, 35, 13]
  dataid = mixed.fields["geom_dataid"]
  assert dataid.shape == (4, mixed.model.ngeom)
  for w, i in enumerate(world_task):
    present = set(np.flatnonzero(dataid[w] >= 0)) & set(object_geoms(mixed.model, mixed.object_body))
    assert present == set(mixed.object_geoms[i]), w
  for field in ("body_mass", "body_inertia", "body_ipos", "dof_invweight0"):
    assert field in mixed.fields, field
  physics = WarpPhysics(mixed, "cpu", PhysicsCfg(backend="warp"))
  singles = [WarpPhysics(mixed_lib.build_mixed((objects[i],), np.zeros(1, dtype=int)), "cpu", PhysicsCfg(backend="warp")) for i in world_task]
  for w, single in enumerate(singles):
    single.set_state(torch.tensor([True]), torch.tensor(tasks[world_task[w]].qpos_init[None]), torch.zeros(1, 35))
  rng = np.random.default_rng(1)
  worlds = torch.ones(4, dtype=torch.bool)
  worst = np.zeros((4, 3))
  for _ in range(NSTEP):
    ctrl = torch.tensor(rng.uniform(0.0, 1.0, (4, 45)))
    physics.set_state(worlds, torch.cat([s.qpos for s in singles]), torch.cat([s.qvel for s in singles]))
    physics.act[:] = torch.cat([s.act for s in singles])
    physics.ctrl[:] = ctrl
    physics.xipos.fill_(float("nan"))
    physics.step()
    for w, single in enumerate(singles):
      single.ctrl[0] = ctrl[w]
      single.step()
      body = tasks[world_task[w]].object_body
      errors = (
        (physics.qpos[w] - single.qpos[0]).abs().max(),
        (physics.act[w] - single.act[0]).abs().max(),
        (physics.xipos[w, body] - single.xipos[0, body]).abs().max(),
      )
      worst[w] = np.maximum(worst[w], [float(e) for e in errors])
  assert not physics.overflow().overflowed
  print("worst |mixed - single| (qpos, act, object COM) per world:", worst)
  for w, i in enumerate(world_task):
    assert worst[w, 0] < QPOS_TOL[NAMES[i]], (NAMES[i], worst[w])
    assert worst[w, 1] < 1e-6, (NAMES[i], worst[w])
    assert worst[w, 2] < QPOS_TOL[NAMES[i]], (NAMES[i], worst[w])
