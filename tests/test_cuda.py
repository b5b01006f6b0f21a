"""On a CUDA GPU: a control step of the env and of its rsl-rl adapter never synchronises with the host, the
block size of the convex-collision kernels changes how the GPU schedules them, not the physics,
`PhysicsCfg.multiccd` and `multiccd_objects` reach the CUDA collision kernels, the captured graph skips the kernels whose work
no step uses and nothing else, and groups stepped side by side on streams of their own read their controls and hand back their
state as they do one after the other.

A synchronisation inside a step (a `.item()`, a tensor built from Python data, boolean-mask indexing) stalls
the CPU until the GPU has finished the physics graph, and the GPU then idles while the CPU launches the rest of
the step. torch's sync debug mode turns each such call into an error. Skipped without a GPU (CI has none).
"""

import dataclasses
from contextlib import contextmanager

import mujoco
import mujoco_warp
import numpy as np
import pytest
import torch

from myodex_warp.bench.run import uniform_actions
from myodex_warp.envs.config import EnvCfg
from myodex_warp.envs.myodex_env import NU, MyoDexEnv
from myodex_warp.envs.rsl_rl import RslRlVecEnv
from myodex_warp.sim import mixed as mixed_lib
from myodex_warp.sim.physics import PhysicsCfg, WarpPhysics, make_physics
from myodex_warp.sim.scene import load_task

pytestmark = pytest.mark.skipif(not torch.cuda.is_available(), reason="no CUDA GPU")


@contextmanager
def no_host_sync():
  """Turns every synchronisation with the host inside the block into an error (after waiting for the device)."""
  torch.cuda.synchronize()
  torch.cuda.set_sync_debug_mode("error")
  try:
    yield
  finally:
    torch.cuda.set_sync_debug_mode("default")


def test_steps_do_not_synchronise_with_the_host():
  # Episodes of two steps, so that resets happen inside the checked steps.
  env = MyoDexEnv(EnvCfg(tasks=("pretrain14",), num_envs=64, device="cuda", episode_length=2))
  vec = RslRlVecEnv(env, log_interval=1000)
  generator = torch.Generator(device="cuda").manual_seed(0)
  actions = torch.rand(8, env.num_envs, NU, device="cuda", generator=generator) * 2 - 1
  # The first step compiles the kernels and captures the physics graph, which synchronises by design.
  env.step(actions[0])
  with no_host_sync():
    for a in actions[1:4]:
      env.step(a)
    for a in actions[4:]:
      vec.step(a)
  torch.cuda.synchronize()
  assert env.step_count.max().item() <= 2
  assert torch.isfinite(env.obs["policy"]).all()


def _sorted_contacts(physics: WarpPhysics) -> tuple[np.ndarray, np.ndarray]:
  """The contacts of the current qpos, sorted: (worldid, geom1, geom2) rows (ncon, 3), (dist, pos) rows (ncon, 4)."""
  physics.forward()
  mujoco_warp.collision(physics.m, physics.d)
  n = int(physics.d.nacon.numpy()[0])
  contact = physics.d.contact
  ids = np.column_stack([contact.worldid.numpy()[:n], contact.geom.numpy()[:n]])
  values = np.column_stack([contact.dist.numpy()[:n], contact.pos.numpy()[:n]])
  order = np.lexsort((*values.T[::-1], *ids.T[::-1]))
  return ids[order], values[order]


def test_ccd_block_dim_leaves_the_physics_alone():
  # A state deep in contact: three control steps of the gpu preset's physics from the pre-grasp.
  cfg = EnvCfg(tasks=("pretrain14",), num_envs=256, device="cuda", world_order="grouped", physics=PhysicsCfg(ccd_iterations=16))
  env = MyoDexEnv(cfg)
  for a in uniform_actions(3, env.num_envs, "cuda"):
    env.step(a)
  ids, values = _sorted_contacts(env.physics)
  assert len(ids) > env.num_envs, "the hands should touch the objects"
  everywhere = torch.ones(env.num_envs, dtype=torch.bool, device="cuda")
  for block_dim in (32, 128):
    physics = WarpPhysics(env.mixed, "cuda", PhysicsCfg(ccd_iterations=16, ccd_block_dim=block_dim))
    physics.set_state(everywhere, env.physics.qpos, env.physics.qvel)
    # The same state gives the same contacts: only the order in which the threads write them differs. (Over
    # steps that order changes the solver's sums in float32, and contact-rich worlds amplify such round-off to
    # 18 mm within three control steps on an H100, so trajectories are not the check.)
    other_ids, other_values = _sorted_contacts(physics)
    np.testing.assert_array_equal(other_ids, ids, err_msg=f"block_dim {block_dim}")
    np.testing.assert_allclose(other_values, values, rtol=0, atol=1e-6, err_msg=f"block_dim {block_dim}")


@pytest.mark.parametrize(("multiccd", "ncon"), [(True, 43), (False, 25)])
def test_multiccd_reaches_the_cuda_kernels(multiccd, ncon):
  # MuJoCo C, then 16 identical worlds on the GPU: one control step of zero controls from the wineglass's
  # pre-grasp, whose convex pieces rest on the table (the CPU's counts:
  # tests/test_reliability.py::test_multiccd_reaches_both_backends).
  nworld = 16
  mixed = mixed_lib.build_mixed(("wineglass",), np.zeros(nworld, dtype=int))
  reference = mixed_lib.world_models(mixed, ccd_iterations=16, multiccd=multiccd)[0]
  task = load_task("wineglass-drink2")
  d = mujoco.MjData(reference)
  d.qpos[:] = task.qpos_init
  counts = []
  for _ in range(10):
    mujoco.mj_step(reference, d)
    counts.append(d.ncon)
  assert d.ncon == ncon
  physics = WarpPhysics(mixed, "cuda", PhysicsCfg(ccd_iterations=16, multiccd=multiccd))
  qpos = torch.tensor(task.qpos_init, dtype=torch.float32, device="cuda").expand(nworld, -1)
  physics.set_state(torch.ones(nworld, dtype=torch.bool, device="cuda"), qpos, torch.zeros_like(qpos))
  physics.step()
  # overflow() reads and clears the peaks, so it is read once. ncon_max counts the contacts of all worlds in
  # the busiest physics step, the first from the pre-grasp; float32 may see a contact at the margin come or go
  # per world.
  total = physics.overflow().ncon_max
  assert abs(total - nworld * max(counts)) <= nworld, (total, counts)
  # The first step ran eagerly and captured the graph; the next runs the graph, peaks included.
  physics.step()
  assert physics.overflow().nefc_max > 0


def test_the_captured_step_skips_the_unused_kernels_alone():
  # 64 worlds of pretrain14 from their pre-grasps, one physics step each way, the second from the captured graph:
  # the default's graph skips the unused kernels (the wrap points stay zero) and computes the same state. Float
  # atomics in the tendon and solver kernels may add in another order on the GPU, so the states agree to
  # round-off, not to the bit as on the CPU (tests/test_physics_parity.py); tendon lengths and forces are those
  # of the start state, the velocities one solver step from it. The gpu preset's 16 CCD iterations.
  physics_cfg = PhysicsCfg(ccd_iterations=16)
  env = MyoDexEnv(EnvCfg(tasks=("pretrain14",), num_envs=64, device="cuda", physics=physics_cfg))
  ctrl = env.actions_to_ctrl(uniform_actions(1, env.num_envs, "cuda")[0]).to(env.physics.ctrl.dtype)
  everywhere = torch.ones(env.num_envs, dtype=torch.bool, device="cuda")
  states = {}
  for skip in (True, False):
    physics = WarpPhysics(env.mixed, "cuda", dataclasses.replace(physics_cfg, nsubstep=1, skip_unused_kernels=skip))
    # The first step compiles and captures the graph; the second launches it.
    for _ in range(2):
      physics.set_state(everywhere, env.physics.qpos, env.physics.qvel)
      physics.ctrl.copy_(ctrl)
      physics.step()
    states[skip] = physics
  skipped, computed = states[True], states[False]
  assert skipped._graph is not None and computed._graph is not None and len(skipped.skipped) == 3
  assert not skipped.d.wrap_xpos.numpy().any() and computed.d.wrap_xpos.numpy().any()
  for name, tolerance in (("ten_length", 1e-5), ("actuator_force", 1e-3), ("act", 1e-6), ("qpos", 1e-4), ("qvel", 1e-2)):
    torch.testing.assert_close(getattr(skipped, name), getattr(computed, name), rtol=0, atol=tolerance, msg=name)


def test_multiccd_objects_reach_their_own_cuda_graph():
  # The CPU twin: tests/test_reliability.py::test_multiccd_objects_step_as_a_group_of_their_own. Pre-grasp
  # contacts per world on the GPU, for the grouped physics and for each setting alone; float32 may see a
  # contact at the margin come or go.
  mixed = mixed_lib.build_mixed(("airplane", "wineglass"), np.arange(16) % 2)
  qpos = torch.stack([torch.tensor(load_task(t).qpos_init) for t in ("airplane-fly1", "wineglass-drink2")] * 8).cuda()
  everywhere = torch.ones(16, dtype=torch.bool, device="cuda")

  def contacts(physics: WarpPhysics, rows: torch.Tensor) -> np.ndarray:
    physics.set_state(torch.ones(len(rows), dtype=torch.bool, device="cuda"), rows, torch.zeros_like(rows))
    return np.bincount(_sorted_contacts(physics)[0][:, 0], minlength=len(rows))

  grouped = make_physics(mixed, "cuda", PhysicsCfg(ccd_iterations=16, multiccd=False, multiccd_objects=("wineglass",)))
  # Airplane with one contact a pair, wineglass with several: 11 and 46 on the CPU.
  for group, worlds, multiccd, ncon in ((grouped.groups[0], np.arange(0, 16, 2), False, 11), (grouped.groups[1], np.arange(1, 16, 2), True, 46)):
    alone = contacts(WarpPhysics(mixed, "cuda", PhysicsCfg(ccd_iterations=16, multiccd=multiccd)), qpos)[worlds]
    assert np.abs(alone - ncon).max() <= 1, (multiccd, alone)
    assert np.abs(contacts(group, qpos[worlds]) - alone).max() <= 1, (multiccd, alone)
  # Two control steps through each group's captured graph.
  grouped.set_state(everywhere, qpos, torch.zeros_like(qpos))
  for _ in range(2):
    grouped.ctrl.fill_(0.2)
    grouped.step()
  assert all(group._graph is not None for group in grouped.groups)
  assert torch.isfinite(grouped.qpos).all() and not torch.equal(grouped.qpos, qpos.to(grouped.qpos.dtype))


def test_concurrent_groups_keep_their_order_with_the_env():
  # Muscle activation dynamics read only act and ctrl, so act is the same whatever order the contacts come in: a
  # group that stepped before its controls were copied would be off by a whole control step's change. The
  # gathered tensors must equal each group's own once the device is idle, or the gather read a group mid-step.
  nworld = 512
  mixed = mixed_lib.build_mixed(("airplane", "wineglass"), np.arange(nworld) % 2)
  pre_grasps = [torch.tensor(load_task(t).qpos_init) for t in ("airplane-fly1", "wineglass-drink2")]
  qpos = torch.stack(pre_grasps * (nworld // 2)).cuda()
  everywhere = torch.ones(nworld, dtype=torch.bool, device="cuda")
  generator = torch.Generator(device="cuda").manual_seed(0)
  ctrl = torch.rand(4, nworld, mixed.model.nu, device="cuda", generator=generator)
  cfg = PhysicsCfg(ccd_iterations=16, multiccd=False, multiccd_objects=("wineglass",))
  states = {}
  for concurrent in (False, True):
    physics = make_physics(mixed, "cuda", dataclasses.replace(cfg, concurrent_groups=concurrent))
    physics.set_state(everywhere, qpos, torch.zeros(nworld, physics.qvel.shape[1], device="cuda"))
    # The first step compiles and captures, which synchronises by design.
    physics.ctrl.copy_(ctrl[0])
    physics.step()
    with no_host_sync():
      for step_ctrl in ctrl[1:]:
        physics.ctrl.copy_(step_ctrl)
        physics.step()
    torch.cuda.synchronize()
    states[concurrent] = physics
  concurrent, sequential = states[True], states[False]
  assert [g._stream is None for g in concurrent.groups] == [True, False]
  assert all(g._stream is None for g in sequential.groups)
  assert not torch.equal(concurrent.act, torch.zeros_like(concurrent.act))
  torch.testing.assert_close(concurrent.act, sequential.act, rtol=0, atol=1e-6)
  for group, index in zip(concurrent.groups, concurrent._index):
    for name in ("qpos", "act", "xipos"):
      assert torch.equal(getattr(concurrent, name)[index], getattr(group, name)), name


def test_adroit_steps_do_not_synchronise_with_the_host():
  """The Adroit tasks' terms (per-task episode lengths, the held-position success, the hand points) and the bias
  compensation inside the captured graph keep a step free of host synchronisation."""
  from myodex_warp.envs.config import env_cfg

  env = MyoDexEnv(env_cfg(tasks=("adroit_pretrain14",), num_envs=64, device="cuda", episode_length=3))
  generator = torch.Generator(device="cuda").manual_seed(0)
  actions = torch.rand(8, env.num_envs, env.num_actions, device="cuda", generator=generator) * 2 - 1
  env.step(actions[0])
  with no_host_sync():
    for a in actions[1:]:
      env.step(a)
  torch.cuda.synchronize()
  assert torch.isfinite(env.obs["policy"]).all() and env.metrics.pop(env.task_names)
