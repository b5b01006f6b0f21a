"""The MuJoCo C backend (`MujocoPhysics`) against plain MuJoCo C stepping and against MuJoCo Warp.

All tests share one mixed model of three objects in four worlds (airplane, cup, stamp, airplane), so each object
is stepped with its own single-object model and one object twice.
"""

import mujoco
import numpy as np
import pytest
import torch

from myodex_warp.errors import MyoDexError
from myodex_warp.sim import mixed as mixed_lib
from myodex_warp.sim.physics import MujocoPhysics, PhysicsCfg, WarpPhysics, make_physics
from myodex_warp.sim.scene import load_task

NAMES = ("airplane-fly1", "cup-drink1", "stamp-stamp1")
WORLD_TASK = np.array([0, 1, 2, 0])
OUTPUTS = ("actuator_force", "ten_length", "xipos", "ximat")
"""The tensors that only a step writes; they are poisoned before it so that an unwritten entry fails."""


@pytest.fixture(scope="module")
def tasks():
  return [load_task(n) for n in NAMES]


@pytest.fixture(scope="module")
def mixed(tasks):
  return mixed_lib.build_mixed(tuple(t.task.object for t in tasks), WORLD_TASK)


def _pregrasp(tasks) -> tuple[torch.Tensor, torch.Tensor]:
  """The pre-grasp qpos (nworld, nq) of each world's task and zero qvel (nworld, nv)."""
  qpos = torch.tensor(np.stack([tasks[i].qpos_init for i in WORLD_TASK]))
  return qpos, torch.zeros_like(qpos)


def _mujoco_physics(mixed, tasks) -> MujocoPhysics:
  physics = MujocoPhysics(mixed, "cpu", PhysicsCfg(backend="mujoco", nthread=2))
  physics.set_state(torch.ones(len(WORLD_TASK), dtype=torch.bool), *_pregrasp(tasks))
  return physics


def _kinematics(model: mujoco.MjModel, qpos: np.ndarray) -> mujoco.MjData:
  data = mujoco.MjData(model)
  data.qpos[:] = qpos
  mujoco.mj_kinematics(model, data)
  return data


def test_make_physics_picks_the_backend(mixed):
  assert isinstance(make_physics(mixed, "cpu", PhysicsCfg()), MujocoPhysics)
  with pytest.raises(MyoDexError, match="accepted: auto, warp, mujoco"):
    make_physics(mixed, "cpu", PhysicsCfg(backend="bullet"))
  with pytest.raises(MyoDexError, match="runs on the CPU"):
    MujocoPhysics(mixed, "cuda", PhysicsCfg())


def test_mujoco_physics_is_plain_mujoco_stepping(mixed, tasks):
  """Five control steps equal per-world `mj_step` on each world's single-object model and MjData, bit for bit,
  although the backend steps every world on its thread's MjData of the mixed model."""
  physics = _mujoco_physics(mixed, tasks)
  models = [mixed.singles[o] for o in mixed.world_object]
  datas = [mujoco.MjData(m) for m in models]
  qpos0, _ = _pregrasp(tasks)
  for data, qpos in zip(datas, qpos0.numpy()):
    data.qpos[:] = qpos
  rng = np.random.default_rng(2)
  for _ in range(5):
    ctrl = rng.uniform(0.0, 1.0, physics.ctrl.shape)
    physics.ctrl[:] = torch.from_numpy(ctrl)
    for name in OUTPUTS:
      getattr(physics, name).fill_(float("nan"))
    physics.step()
    for model, data, c in zip(models, datas, ctrl):
      data.ctrl[:] = c
      mujoco.mj_step(model, data, nstep=10)
  for w, (model, data) in enumerate(zip(models, datas)):
    for name in ("qpos", "qvel", "act", "actuator_force", "ten_length"):
      np.testing.assert_array_equal(getattr(physics, name)[w].numpy(), getattr(data, name), err_msg=name)
    assert physics.time[w].item() == data.time
    final = _kinematics(model, data.qpos)
    np.testing.assert_array_equal(physics.xipos[w].numpy(), final.xipos)
    np.testing.assert_array_equal(physics.ximat[w].numpy().reshape(-1, 9), final.ximat)
  overflow = physics.overflow()
  assert not overflow.overflowed and not overflow.messages
  assert overflow.ncon_max > 0 and overflow.nefc_max > 0


def test_set_state_resets_only_the_given_worlds(mixed, tasks):
  physics = _mujoco_physics(mixed, tasks)
  rng = np.random.default_rng(3)
  for _ in range(2):
    physics.ctrl[:] = torch.from_numpy(rng.uniform(0.0, 1.0, physics.ctrl.shape))
    physics.step()
  before = {name: getattr(physics, name).clone() for name in ("qpos", "qvel", "act", "ctrl", "time", "xipos", "ximat")}
  mask = torch.tensor([False, True, False, True])
  qpos, qvel = _pregrasp(tasks)
  qvel = torch.from_numpy(rng.normal(0.0, 0.1, qvel.shape))
  # The rows of the worlds that are not reset must be ignored, so they hold NaN.
  qpos[~mask], qvel[~mask] = float("nan"), float("nan")
  physics.set_state(mask, qpos, qvel)
  for name, value in before.items():
    assert torch.equal(getattr(physics, name)[~mask], value[~mask]), name
  assert torch.equal(physics.qpos[mask], qpos[mask])
  assert torch.equal(physics.qvel[mask], qvel[mask])
  for name in ("act", "ctrl", "time"):
    assert not getattr(physics, name)[mask].any(), name
  reset = np.flatnonzero(mask.numpy())
  for w in reset:
    model = mixed.singles[mixed.world_object[w]]
    np.testing.assert_array_equal(physics.xipos[w].numpy(), _kinematics(model, qpos[w].numpy()).xipos)
  # A reset world then steps as a fresh MjData from that state: mj_resetData also cleared its warmstart.
  physics.step()
  for w in reset:
    model = mixed.singles[mixed.world_object[w]]
    data = mujoco.MjData(model)
    data.qpos[:], data.qvel[:] = qpos[w].numpy(), qvel[w].numpy()
    mujoco.mj_step(model, data, nstep=10)
    np.testing.assert_array_equal(physics.qpos[w].numpy(), data.qpos)
  with pytest.raises(MyoDexError, match="bool mask of shape"):
    physics.set_state(torch.tensor([1, 3]), qpos, qvel)


@pytest.mark.parametrize("device", ["cpu", pytest.param("cuda", marks=pytest.mark.skipif(not torch.cuda.is_available(), reason="no CUDA GPU"))])
def test_backends_agree(mixed, tasks, device):
  """MuJoCo Warp (float32, on Warp's CPU device or CUDA) follows MuJoCo C through 20 control steps of seeded
  controls.

  Before every control step Warp's state is set to the C state, so each comparison measures one control step:
  differences between float32 and float64 grow chaotically through the contacts otherwise. Measured worst
  differences per control step (seeds 4-6): qpos 2.0e-3, in the airplane's object hinges while its contacts
  form, and below 6e-4 elsewhere; object COM 1.1e-4; act 1.5e-7. The tolerances leave a margin of 2.5-9. On
  CUDA (one H200, seed 4) qpos reached 4.4e-3 and the object COM 2.0e-4: the GPU rounds its float32 arithmetic
  differently (fused multiply-adds, the order of parallel sums), so its qpos tolerance is twice as wide.
  """
  c_physics = _mujoco_physics(mixed, tasks)
  warp = WarpPhysics(mixed, device, PhysicsCfg(backend="warp"))
  body = mixed.object_body
  worlds = torch.ones(len(WORLD_TASK), dtype=torch.bool)
  rng = np.random.default_rng(4)
  worst = np.zeros((len(WORLD_TASK), 3))
  for _ in range(20):
    ctrl = torch.from_numpy(rng.uniform(0.0, 1.0, c_physics.ctrl.shape))
    warp.set_state(worlds.to(device), c_physics.qpos.to(device), c_physics.qvel.to(device))
    warp.act[:] = c_physics.act.to(device)
    warp.time[:] = c_physics.time.to(device)
    warp.ctrl[:] = ctrl.to(device)
    c_physics.ctrl[:] = ctrl
    warp.step()
    c_physics.step()
    errors = (
      (warp.qpos.double().cpu() - c_physics.qpos).abs().amax(1),
      (warp.act.double().cpu() - c_physics.act).abs().amax(1),
      (warp.xipos[:, body].double().cpu() - c_physics.xipos[:, body]).abs().amax(1),
    )
    worst = np.maximum(worst, torch.stack(errors, 1).numpy())
  print("worst |warp - mujoco| (qpos, act, object COM) per world:", worst)
  assert not warp.overflow().overflowed
  assert (worst[:, 0] < (5e-3 if device == "cpu" else 1e-2)).all(), worst
  assert (worst[:, 1] < 1e-6).all(), worst
  assert (worst[:, 2] < 1e-3).all(), worst
