"""MuJoCo Warp (Warp's CPU device) against MuJoCo C on the same MyoDM scenes.

From each task's pre-grasp, seeded random muscle and arm controls are held for a control step (10 physics
steps). Before every control step the Warp state is set to MuJoCo C's, so that each comparison measures one
control step of physics rather than the chaotic growth of earlier differences. MuJoCo Warp computes in float32
and MuJoCo C in float64; the tolerances below are what that allows on these scenes:

- act and ten_length are smooth functions of the state and agree closely everywhere;
- airplane and cup agree to a few 1e-4 in qpos;
- the wineglass's visual hull starts 5.7 cm inside the table, and the stiff contact forces (about 600 N on a
  light object) make its object joints sensitive to float32 round-off: about 1e-2 in qpos per control step.
"""

import mujoco
import numpy as np
import pytest
import torch

from myodex_warp.sim import mixed as mixed_lib
from myodex_warp.sim.physics import PhysicsCfg, WarpPhysics
from myodex_warp.sim.scene import load_task

NSTEP = 20
# task: (qpos, qvel, relative actuator_force) tolerances.
TOLERANCE = {
  "airplane-fly1": (2e-3, 0.5, 2e-3),
  "cup-drink1": (2e-3, 0.5, 2e-3),
  "wineglass-drink2": (5e-2, 5.0, 0.5),
}
ACT_TOL = 1e-6
TEN_LENGTH_TOL = 5e-3


def _single_world_physics(task):
  mixed = mixed_lib.build_mixed((task.task.object,), np.zeros(1, dtype=int))
  return WarpPhysics(mixed, "cpu", PhysicsCfg(backend="warp"))


@pytest.mark.parametrize("name", sorted(TOLERANCE))
def test_warp_matches_mujoco_c(name):
  task = load_task(name)
  physics = _single_world_physics(task)
  data = mujoco.MjData(task.model)
  data.qpos[:] = task.qpos_init
  rng = np.random.default_rng(0)
  qpos_tol, qvel_tol, force_tol = TOLERANCE[name]
  worst = dict(qpos=0.0, qvel=0.0, act=0.0, force=0.0, ten=0.0)
  for _ in range(NSTEP):
    ctrl = rng.uniform(0.0, 1.0, task.model.nu)
    physics.set_state(torch.tensor([True]), torch.tensor(data.qpos[None]), torch.tensor(data.qvel[None]))
    physics.act[0] = torch.tensor(data.act)
    physics.time[0] = data.time
    physics.ctrl[0] = torch.tensor(ctrl)
    # Poison what the step must write, so that an unwritten entry fails the comparison.
    physics.actuator_force.fill_(float("nan"))
    physics.ten_length.fill_(float("nan"))
    physics.step()
    data.ctrl[:] = ctrl
    mujoco.mj_step(task.model, data, nstep=10)
    # Both sides hold the actuator forces and tendon lengths of the last physics step's forward pass.
    c_force, c_ten = data.actuator_force.copy(), data.ten_length.copy()
    mujoco.mj_kinematics(task.model, data)
    worst["qpos"] = max(worst["qpos"], np.abs(physics.qpos[0].numpy() - data.qpos).max())
    worst["qvel"] = max(worst["qvel"], np.abs(physics.qvel[0].numpy() - data.qvel).max())
    worst["act"] = max(worst["act"], np.abs(physics.act[0].numpy() - data.act).max())
    force = physics.actuator_force[0].numpy()
    worst["force"] = max(worst["force"], np.abs(force - c_force).max() / np.abs(c_force).max())
    worst["ten"] = max(worst["ten"], np.abs(physics.ten_length[0].numpy() - c_ten).max())
    xipos = physics.xipos[0].numpy()
    np.testing.assert_allclose(xipos[task.object_body], data.xipos[task.object_body], atol=qpos_tol)
  overflow = physics.overflow()
  assert not overflow.overflowed, overflow.messages
  assert worst["qpos"] < qpos_tol, worst
  assert worst["qvel"] < qvel_tol, worst
  assert worst["act"] < ACT_TOL, worst
  assert worst["force"] < force_tol, worst
  assert worst["ten"] < TEN_LENGTH_TOL, worst
