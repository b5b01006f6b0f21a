"""The gpu preset's PPO machinery alone, on synthetic rollouts: no physics, no env.

    python scripts/ppo_update_bench.py [NUM_ENVS ...] [--out ppo_update.json]

For each batch size it builds rsl-rl's PPO exactly as the gpu preset configures it (`rsl_rl_cfg(gpu_preset())`,
observations of the MyoDex sizes), fills one iteration's storage with random observations through the real
`act` / `process_env_step` / `compute_returns` calls, and times them and the update under fp32, tf32 and bf16
(`ppo.update_precision`). It needs torch, rsl-rl, tensordict and mujoco (for the config), not MuJoCo Warp, so it
runs on a GPU machine before anything is compiled. The seconds it prints are what PPO adds to an iteration
beside the env; `myodex profile-train` measures the same on the real training loop.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import torch
from rsl_rl.algorithms import PPO
from tensordict import TensorDict

from myodex_warp.bench.run import device_sync, timed
from myodex_warp.bench.train_profile import time_update
from myodex_warp.envs.myodex_env import NU
from myodex_warp.training.config import UPDATE_PRECISIONS, gpu_preset, rsl_rl_cfg

# The size of the default policy observation (`MyoDexEnv.obs_dims["policy"]` on pretrain14).
OBS_DIM = 271
DEVICE = "cuda" if torch.cuda.is_available() else "cpu"


class _Env:
  def __init__(self, num_envs: int):
    self.num_envs, self.num_actions = num_envs, NU


def _timed(fn, repeats: int) -> list[float]:
  return [timed(fn, 1, device_sync(DEVICE)) for _ in range(repeats)]


def bench(num_envs: int, repeats: int = 3) -> dict:
  cfg = gpu_preset()
  cfg.env.num_envs = num_envs
  train_cfg = {**rsl_rl_cfg(cfg), "multi_gpu": None}
  steps = train_cfg["num_steps_per_env"]
  generator = torch.Generator(device=DEVICE).manual_seed(0)

  def observations() -> TensorDict:
    policy = torch.randn(num_envs, OBS_DIM, device=DEVICE, generator=generator)
    return TensorDict({"policy": policy, "critic": policy}, batch_size=[num_envs], device=DEVICE)

  alg = PPO.construct_algorithm(observations(), _Env(num_envs), train_cfg, DEVICE)
  alg.train_mode()
  obs = [observations() for _ in range(steps + 1)]
  rewards = torch.randn(steps, num_envs, device=DEVICE, generator=generator)
  dones = torch.rand(steps, num_envs, device=DEVICE, generator=generator) < 0.05
  extras = {"time_outs": torch.zeros(num_envs, dtype=torch.bool, device=DEVICE)}

  def rollout() -> None:
    alg.storage.clear()
    with torch.inference_mode():
      for k in range(steps):
        alg.act(obs[k])
        alg.process_env_step(obs[k + 1], rewards[k], dones[k], extras)
      alg.compute_returns(obs[steps])

  result = {"num_envs": num_envs, "samples": num_envs * steps, "rollout_s": _timed(rollout, repeats), "update_s": {}}
  for precision in UPDATE_PRECISIONS:
    # The first update of each precision warms its kernels up and is left out.
    result["update_s"][precision] = time_update(alg, precision, repeats + 1, device_sync(DEVICE))[1:]
  return result


def main(argv: list[str]) -> None:
  parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
  parser.add_argument("num_envs", type=int, nargs="*", default=[8192, 16384, 32768])
  parser.add_argument("--out", default="ppo_update.json")
  args = parser.parse_args(argv)
  rows = [bench(n) for n in args.num_envs]
  device = torch.cuda.get_device_name() if DEVICE == "cuda" else "cpu"
  Path(args.out).write_text(json.dumps({"device": device, "torch": torch.__version__, "rows": rows}, indent=1))
  for r in rows:
    updates = "  ".join(f"{p} {min(v):.3f} s" for p, v in r["update_s"].items())
    print(f"{r['num_envs']:>6} worlds: PPO collection calls {min(r['rollout_s']):.3f} s, update {updates}")
  print(f"wrote {args.out}")


if __name__ == "__main__":
  main(sys.argv[1:])
