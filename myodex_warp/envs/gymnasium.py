"""The batched environment as a Gymnasium 1.x vector environment, for PPO or SAC code written against Gymnasium.

  import gymnasium, myodex_warp.gym
  envs = gymnasium.make_vec("myodex/MyoHandAirplaneFly-v0", num_envs=4096, device="cuda")

`myodex_warp.gym` registers every task and split; `make_vec_env` is their vector entry point. One
`MyoDexVectorEnv` wraps one `MyoDexEnv`, so a split's worlds share one batch exactly as in training.

- Arrays: observations, rewards, terminations and truncations are batched torch tensors on the environment's
  device (`(num_envs, dim)` float32, `(num_envs,)` float32 and bool); actions may be a torch tensor or a NumPy
  array. `arrays="numpy"` returns NumPy arrays instead (`NumpyArrays`), copied to the host every step.
- Autoreset: `MyoDexEnv.step` resets a finished world inside the step that finished it, which is Gymnasium's
  same-step mode (`metadata["autoreset_mode"]` is `AutoresetMode.SAME_STEP`): the returned observation of such
  a world is the first of its next episode, and the last one of the finished episode is in `info["final_obs"]`.
- `terminated`: the object left its reference or the hand (or the world's physics became non-finite);
  `truncated`: the episode reached its length (`max_episode_steps`, 75 control steps of 0.02 s by default).
- `info` of every step holds the same keys, so that reading it never waits for the device: `final_obs`
  (num_envs, dim) and `episode` {r, l, success, error, orientation, solved, lifted} (num_envs,) each, valid in the rows
  where the masks `_final_obs` and `_episode` are set (the worlds whose episode ended this step); `final_info`
  {episode, _episode} repeats the episode where Gymnasium's same-step mode puts a finished world's last info.
  `r` is the return and `l` the length; S, E and O are the paper's success, error and orientation
  (`myodex_warp.mdp.metrics`).
"""

from __future__ import annotations

from typing import Any

import gymnasium
import numpy as np
import torch
from gymnasium.spaces import Box
from gymnasium.vector import AutoresetMode, VectorEnv, VectorWrapper
from gymnasium.vector.utils import batch_space

from myodex_warp.envs.config import EnvCfg
from myodex_warp.envs.myodex_env import MyoDexEnv
from myodex_warp.errors import MyoDexError, unknown_value
from myodex_warp.mdp.observations import MYOSUITE_TERMS, ObservationCfg
from myodex_warp.sim.physics import PhysicsCfg

OBSERVATIONS = {"default": ObservationCfg().policy, "myosuite": MYOSUITE_TERMS}
"""Observation sets: the project's policy observation, or MyoSuite's 142 values in its order."""
ARRAYS = ("torch", "numpy")


class MyoDexVectorEnv(VectorEnv):
  """`num_envs` MyoDM worlds of one `MyoDexEnv` behind Gymnasium's vector API (see the module docstring)."""

  metadata = {"autoreset_mode": AutoresetMode.SAME_STEP, "render_modes": []}

  def __init__(self, cfg: EnvCfg):
    self.env = MyoDexEnv(cfg)
    self.num_envs = cfg.num_envs
    self.device = torch.device(self.env.device)
    self.single_observation_space = Box(-np.inf, np.inf, (self.env.obs_dims["policy"],), np.float32)
    self.single_action_space = Box(-1.0, 1.0, (self.env.num_actions,), np.float32)
    self.observation_space = batch_space(self.single_observation_space, self.num_envs)
    self.action_space = batch_space(self.single_action_space, self.num_envs)
    self._return = torch.zeros(self.num_envs, device=self.device)

  def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[torch.Tensor, dict]:
    """Resets every world to its task's pre-grasp; `seed` reseeds the observation noise, the only randomness."""
    super().reset(seed=seed)
    if options:
      raise MyoDexError(f"reset options {sorted(options)} are not supported; every world resets, with no options")
    obs = self.env.reset(seed)
    self._return.zero_()
    return obs["policy"], {}

  def step(self, actions) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor, dict]:
    result = self.env.step(torch.as_tensor(actions, dtype=torch.float32, device=self.device))
    done = result.terminated | result.time_out
    episode_return = self._return + result.reward
    self._return = torch.where(done, 0.0, episode_return)
    finished = self.env.metrics.finished()
    episode = {"r": torch.where(done, episode_return, 0.0), "l": finished.pop("length").to(torch.int32), **finished}
    info = {
      # The observation the finished worlds would have had, had they not been reset.
      "final_obs": self.env.observe(result.ctx)["policy"],
      "_final_obs": done,
      "final_info": {"episode": episode, "_episode": done},
      "_final_info": done,
      "episode": episode,
      "_episode": done,
    }
    return result.obs["policy"], result.reward, result.terminated, result.time_out, info


class NumpyArrays(VectorWrapper):
  """A torch vector environment seen through NumPy: actions go to the environment's device as float32 tensors,
  and everything returned comes back to the host as NumPy arrays."""

  def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[np.ndarray, dict]:
    return _to_numpy(self.env.reset(seed=seed, options=options))

  def step(self, actions) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict]:
    return _to_numpy(self.env.step(actions))


def _to_numpy(value):
  if isinstance(value, torch.Tensor):
    return value.cpu().numpy()
  if isinstance(value, dict):
    return {k: _to_numpy(v) for k, v in value.items()}
  if isinstance(value, tuple):
    return tuple(_to_numpy(v) for v in value)
  return value


def vector_env_cfg(
  task: str,
  num_envs: int,
  device: str = "cpu",
  obs: str = "default",
  max_episode_steps: int = EnvCfg.episode_length,
  seed: int = 0,
  targets: str = EnvCfg.targets,
  physics: str | PhysicsCfg = "auto",
  cache_dir: str | None = None,
) -> EnvCfg:
  """The EnvCfg of a Gymnasium vector environment: `task` a task name, MyoSuite id or split; `obs` `default`
  or `myosuite`; `physics` a backend name (`auto`, `warp`, `mujoco`) or a whole PhysicsCfg."""
  if obs not in OBSERVATIONS:
    raise unknown_value("obs", obs, OBSERVATIONS)
  if max_episode_steps < 1:
    raise MyoDexError(f"max_episode_steps must be at least 1, got {max_episode_steps}")
  return EnvCfg(
    tasks=(task,),
    num_envs=num_envs,
    device=device,
    episode_length=max_episode_steps,
    seed=seed,
    targets=targets,
    cache_dir=cache_dir,
    physics=physics if isinstance(physics, PhysicsCfg) else PhysicsCfg(backend=physics),
    observations=ObservationCfg(policy=OBSERVATIONS[obs]),
  )


def make_vec_env(num_envs: int, task: str, arrays: str = "torch", **cfg: Any) -> VectorEnv:
  """The vector entry point of every `myodex/...` id: `gymnasium.make_vec(id, num_envs, **kwargs)` calls it with
  the id's task. `arrays` is `torch` or `numpy`; the other keyword arguments are those of `vector_env_cfg`."""
  if arrays not in ARRAYS:
    raise unknown_value("arrays", arrays, ARRAYS)
  env = MyoDexVectorEnv(vector_env_cfg(task, num_envs, **cfg))
  return NumpyArrays(env) if arrays == "numpy" else env


def refuse_single_env(task: str, **_kwargs: Any) -> gymnasium.Env:
  """The entry point of `gymnasium.make`: every world of a MyoDM batch steps together, so there is no single env."""
  raise MyoDexError(f"myodex/ ids are vector environments; use gymnasium.make_vec(id, num_envs=N) for task {task!r}")
