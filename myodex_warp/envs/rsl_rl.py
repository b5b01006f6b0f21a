"""rsl-rl adapter: `MyoDexEnv` as an `rsl_rl.env.VecEnv`.

Observations are a TensorDict with batch size [num_envs] and the groups `policy` and `critic` (use `obs_groups =
{"actor": ["policy"], "critic": ["critic"]}`). `extras["time_outs"]` marks time-outs for value bootstrapping. Once
every `log_interval` steps (set it to the runner's steps per environment, so once per iteration) `extras["log"]`
carries the per-task means of the episodes finished since the last report, under `/task/<name>/success`, `/error`,
`/orientation`, `/solved`, `/episode_length`, `/lifted`, and their means over tasks under `/metrics/...`; the
report is also kept in `last_metrics` for the training loop. Given the `processes` that train one policy together
(torchrun), the report covers the worlds of all of them: every process must step the same number of times, since
the report's sums are collectives.
"""

from __future__ import annotations

import torch
from rsl_rl.env import VecEnv
from tensordict import TensorDict

from myodex_warp.distributed import Processes
from myodex_warp.envs.myodex_env import MyoDexEnv

_LOGGED = {
  "success": "success",
  "error": "error",
  "orientation": "orientation",
  "solved": "solved",
  "length": "episode_length",
  "lifted": "lifted",
}


class RslRlVecEnv(VecEnv):
  """Wraps a MyoDexEnv for rsl-rl's runners."""

  def __init__(self, env: MyoDexEnv, log_interval: int = 1, processes: Processes = Processes()):
    self.env = env
    self.processes = processes
    self.cfg = env.cfg
    self.num_envs = env.num_envs
    self.num_actions = env.num_actions
    self.max_episode_length = env.max_episode_length
    self.device = env.device
    self.log_interval = log_interval
    self.last_metrics: dict[str, dict[str, float]] = {}
    self._steps = 0
    self._reward_sums: dict[str, torch.Tensor] = {}

  @property
  def episode_length_buf(self) -> torch.Tensor:
    return self.env.step_count

  @episode_length_buf.setter
  def episode_length_buf(self, value: torch.Tensor) -> None:
    self.env.step_count = value.to(self.env.step_count)

  def _obs(self, obs: dict[str, torch.Tensor]) -> TensorDict:
    return TensorDict(obs, batch_size=[self.num_envs], device=self.device)

  def get_observations(self) -> TensorDict:
    return self._obs(self.env.obs)

  def reset(self) -> TensorDict:
    return self._obs(self.env.reset())

  def step(self, actions: torch.Tensor) -> tuple[TensorDict, torch.Tensor, torch.Tensor, dict]:
    result = self.env.step(actions)
    dones = result.terminated | result.time_out
    extras: dict = {"time_outs": result.time_out}
    for name, value in result.terms.items():
      self._reward_sums[name] = self._reward_sums.get(name, 0.0) + value.mean()
    self._steps += 1
    if self._steps % self.log_interval == 0:
      extras["log"] = self._report()
    return self._obs(result.obs), result.reward, dones, extras

  def _report(self) -> dict[str, float]:
    self.last_metrics = self.env.pop_metrics(self.processes.sum)
    log: dict[str, float] = {}
    for task, row in self.last_metrics.items():
      for key, name in _LOGGED.items():
        log[f"/task/{task}/{name}"] = row[key]
    if self.last_metrics:
      for key, name in _LOGGED.items():
        log[f"/metrics/{name}"] = sum(r[key] for r in self.last_metrics.values()) / len(self.last_metrics)
      log["/metrics/nonfinite_worlds"] = sum(r["nonfinite"] for r in self.last_metrics.values())
    if self._reward_sums:
      # Every process steps as many worlds, so the mean of the processes' means is the mean over all worlds.
      sums = self.processes.sum(torch.stack(list(self._reward_sums.values()))).tolist()
      for name, total in zip(self._reward_sums, sums):
        log[f"/reward/{name}"] = total / (self.log_interval * self.processes.world_size)
    self._reward_sums = {}
    return log
