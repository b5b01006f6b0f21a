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
import mujoco_warp
import numpy as np
import pytest
import torch
import warp as wp
from mujoco_warp._src import smooth

from myodex_warp.sim import mixed as mixed_lib
from myodex_warp.sim import unused_kernels
from myodex_warp.sim.mount import MountCfg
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


# The lighter, stiffer arm mount of `sim/mount.py`, on one task.
STIFF_MOUNT = MountCfg(skin_mass=False, servo_gain=100.0)
CASES = [(name, MountCfg()) for name in sorted(TOLERANCE)] + [("cup-drink1", STIFF_MOUNT)]


def _single_world_physics(task):
  mixed = mixed_lib.build_mixed((task.task.object,), np.zeros(1, dtype=int), mount=task.mount)
  return WarpPhysics(mixed, "cpu", PhysicsCfg(backend="warp"))


@pytest.mark.parametrize("name, mount", CASES, ids=[f"{n}-{m.describe()}" for n, m in CASES])
def test_warp_matches_mujoco_c(name, mount):
  task = load_task(name, mount=mount)
  physics = _single_world_physics(task)
  # Both sides step the mount asked for: ARTx's servo is MyoSuite's 175 N/m times the gain.
  assert physics.model_host.actuator_gainprm[0, 0] == task.model.actuator_gainprm[0, 0] == 175.0 * mount.servo_gain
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


# Kernels whose work no step uses ---------------------------------------------------------------------------------

WRAP_FIELDS = ("wrap_xpos", "wrap_obj", "ten_wrapadr", "ten_wrapnum")


def _data_arrays(d) -> dict[str, np.ndarray]:
  """Every array of MuJoCo Warp data `d` but the wrap points, contacts' fields flattened in (name: array)."""
  arrays = {}
  for name, value in vars(d).items():
    if isinstance(value, wp.array) and name not in WRAP_FIELDS:
      arrays[name] = value.numpy()
    elif hasattr(value, "__dataclass_fields__"):
      arrays.update({f"{name}.{k}": v.numpy() for k, v in vars(value).items() if isinstance(v, wp.array)})
  return arrays


def test_skipping_unused_kernels_leaves_every_other_field_alone():
  task = load_task("airplane-fly1")
  mixed = mixed_lib.build_mixed((task.task.object,), np.zeros(2, dtype=int))
  ctrl = torch.tensor(np.random.default_rng(0).uniform(0.0, 1.0, (3, 2, task.model.nu)))
  runs = {}
  for skip in (True, False):
    physics = WarpPhysics(mixed, "cpu", PhysicsCfg(backend="warp", skip_unused_kernels=skip))
    qpos = torch.tensor(task.qpos_init)[None].repeat(2, 1)
    physics.set_state(torch.ones(2, dtype=torch.bool), qpos, torch.zeros(2, task.model.nv))
    for step_ctrl in ctrl:
      physics.ctrl.copy_(step_ctrl)
      physics.step()
    runs[skip] = physics
  assert runs[True].skipped == ("_spatial_tendon_wrap", "tendon_armature", "tendon_bias") and runs[False].skipped == ()
  skipped, computed = _data_arrays(runs[True].d), _data_arrays(runs[False].d)
  assert len(skipped) > 100 and skipped.keys() == computed.keys()
  differing = [name for name in skipped if not np.array_equal(skipped[name], computed[name], equal_nan=True)]
  assert not differing
  # The wrap kernel wrote nothing: the points keep the zeros that mujoco_warp.tendon writes before it.
  assert not runs[True].d.wrap_xpos.numpy().any() and not runs[True].d.ten_wrapnum.numpy().any()
  assert (runs[False].d.ten_wrapnum.numpy() > 0).sum() == 2 * task.model.ntendon


def test_wrap_points_match_mujoco_c_and_the_skipping_ends_with_its_block():
  task = load_task("airplane-fly1")
  physics = _single_world_physics(task)
  physics.set_state(torch.tensor([True]), torch.tensor(task.qpos_init)[None], torch.zeros(1, task.model.nv))
  data = mujoco.MjData(task.model)
  data.qpos[:] = task.qpos_init
  mujoco.mj_forward(task.model, data)
  m, d = physics.m, physics.d
  computed = {name: getattr(smooth, name) for name in physics.skipped}
  # Poison the fields mujoco_warp.tendon does not clear before the wrap kernel, so that an unwritten one shows.
  for name in ("ten_wrapadr", "ten_wrapnum"):
    getattr(d, name).fill_(-7)
  with unused_kernels.skipping(unused_kernels.unused_kernels(m)):
    mujoco_warp.forward(m, d)
  assert (d.ten_wrapnum.numpy() == -7).all() and (d.ten_wrapadr.numpy() == -7).all()
  assert {name: getattr(smooth, name) for name in computed} == computed
  mujoco_warp.forward(m, d)
  np.testing.assert_array_equal(d.ten_wrapadr.numpy()[0], data.ten_wrapadr)
  np.testing.assert_array_equal(d.ten_wrapnum.numpy()[0], data.ten_wrapnum)
  nwrap = int(data.ten_wrapadr[-1] + data.ten_wrapnum[-1])
  np.testing.assert_array_equal(d.wrap_obj.numpy()[0].reshape(-1)[:nwrap], data.wrap_obj.reshape(-1)[:nwrap])
  np.testing.assert_allclose(d.wrap_xpos.numpy()[0].reshape(-1, 3)[:nwrap], data.wrap_xpos.reshape(-1, 3)[:nwrap], atol=1e-5)
  with pytest.raises(RuntimeError, match="inside"), unused_kernels.skipping(unused_kernels.unused_kernels(m)):
    raise RuntimeError("inside")
  assert {name: getattr(smooth, name) for name in computed} == computed


def test_only_work_that_no_step_uses_is_skipped():
  m = _single_world_physics(load_task("airplane-fly1")).m
  assert set(unused_kernels.unused_kernels(m)) == {"_spatial_tendon_wrap", "tendon_armature", "tendon_bias"}
  # Acceleration and force sensors read the wrap points; armature makes the tendon terms count.
  m.opt.run_rne_postconstraint = True
  assert set(unused_kernels.unused_kernels(m)) == {"tendon_armature", "tendon_bias"}
  m.tendon_armature.assign(np.full(m.tendon_armature.shape, 0.01, dtype=np.float32))
  assert unused_kernels.unused_kernels(m) == {}
