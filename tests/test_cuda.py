"""On a CUDA GPU: a control step of the env and of its rsl-rl adapter never synchronises with the host.

A synchronisation inside a step (a `.item()`, a tensor built from Python data, boolean-mask indexing) stalls
the CPU until the GPU has finished the physics graph, and the GPU then idles while the CPU launches the rest of
the step. torch's sync debug mode turns each such call into an error. Skipped without a GPU (CI has none).
"""

import pytest
import torch

from myodex_warp.envs.config import EnvCfg
from myodex_warp.envs.myodex_env import NU, MyoDexEnv
from myodex_warp.envs.rsl_rl import RslRlVecEnv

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
