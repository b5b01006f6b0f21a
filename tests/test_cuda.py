"""On a CUDA GPU: a control step of the env and of its rsl-rl adapter never synchronises with the host, and
the block size of the convex-collision kernels changes how the GPU schedules them, not the physics.

A synchronisation inside a step (a `.item()`, a tensor built from Python data, boolean-mask indexing) stalls
the CPU until the GPU has finished the physics graph, and the GPU then idles while the CPU launches the rest of
the step. torch's sync debug mode turns each such call into an error. Skipped without a GPU (CI has none).
"""

import pytest
import torch

from myodex_warp.bench.run import uniform_actions
from myodex_warp.envs.config import EnvCfg
from myodex_warp.envs.myodex_env import NU, MyoDexEnv
from myodex_warp.envs.rsl_rl import RslRlVecEnv
from myodex_warp.sim.physics import PhysicsCfg

pytestmark = pytest.mark.skipif(not torch.cuda.is_available(), reason="no CUDA GPU")


def test_steps_do_not_synchronise_with_the_host():
  # Episodes of two steps, so that resets happen inside the checked steps.
  env = MyoDexEnv(EnvCfg(tasks=("pretrain14",), num_envs=64, device="cuda", episode_length=2))
  vec = RslRlVecEnv(env, log_interval=1000)
  generator = torch.Generator(device="cuda").manual_seed(0)
  actions = torch.rand(8, env.num_envs, NU, device="cuda", generator=generator) * 2 - 1
  # The first step compiles the kernels and captures the physics graph, which synchronises by design.
  env.step(actions[0])
  torch.cuda.synchronize()
  torch.cuda.set_sync_debug_mode("error")
  try:
    for a in actions[1:4]:
      env.step(a)
    for a in actions[4:]:
      vec.step(a)
  finally:
    torch.cuda.set_sync_debug_mode("default")
  torch.cuda.synchronize()
  assert env.step_count.max().item() <= 2
  assert torch.isfinite(env.obs["policy"]).all()


def _grasp_steps(ccd_block_dim: int | None) -> tuple[torch.Tensor, int]:
  """qpos (256, nq) after three control steps of the gpu preset's physics from the pre-grasp, and the contacts."""
  physics = PhysicsCfg(ccd_iterations=16, ccd_block_dim=ccd_block_dim)
  env = MyoDexEnv(EnvCfg(tasks=("pretrain14",), num_envs=256, device="cuda", world_order="grouped", physics=physics))
  for a in uniform_actions(3, env.num_envs, "cuda"):
    env.step(a)
  return env.physics.qpos.clone(), env.physics.overflow().ncon_max


def test_ccd_block_dim_leaves_the_physics_alone():
  qpos, ncon = _grasp_steps(None)
  assert ncon > 256, "the pre-grasp should put the hand in contact with the objects"
  for block_dim in (32, 128):
    other, other_ncon = _grasp_steps(block_dim)
    # Contacts land in the buffer in whatever order the threads finish, so the solver sums them in another
    # order: float32 round-off, far below the millimetres a missed or extra contact would move a world.
    assert abs(other_ncon - ncon) <= 0.01 * ncon, (block_dim, other_ncon, ncon)
    assert (other - qpos).abs().max().item() < 1e-3, block_dim
