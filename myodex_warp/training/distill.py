"""Behaviour-cloning student (the paper's baseline, SPEC §5): imitate single-task experts with one network.

Each expert checkpoint is rolled out on the tasks it was trained on, collecting `pairs_per_expert` (policy
observation, action) pairs; the action is the expert's mean, and the rollout steps with it or, with `noise_std`,
with Gaussian noise added to it, so that the student sees the states its own noise leads to (DART's noise
injection). A fresh actor (MLP `hidden_dims`, the experts' observation normalisation fitted on the collected
set) is trained with Adadelta on the mean squared error to the experts' actions. The student is saved as `<out>/student.pt` in the format of the PPO
checkpoints' actor (kind `student`, no critic), so `evaluate` loads it; `<out>/distill.json` records the
imitation loss before training and after every epoch.
"""

from __future__ import annotations

import dataclasses
import json
import math
from dataclasses import dataclass
from pathlib import Path

import torch
from tensordict import TensorDict

from myodex_warp.envs.myodex_env import MyoDexEnv
from myodex_warp.envs.rsl_rl import RslRlVecEnv
from myodex_warp.errors import MyoDexError
from myodex_warp.files import atomic_write_text
from myodex_warp.training.evaluate import load_policy
from myodex_warp.training.finetune import check_noise_std
from myodex_warp.training.runner import atomic_save, build_actor, env_cfg_from_infos, load_checkpoint


@dataclass
class DistillCfg:
  """Behaviour cloning of expert checkpoints into one student."""

  experts: tuple[str, ...] = ()
  """Expert checkpoints; each is rolled out on its own tasks."""
  pairs_per_expert: int = 1_000_000
  num_envs: int = 64
  """Worlds per expert rollout."""
  epochs: int = 10
  batch_size: int = 256
  learning_rate: float = 0.25
  hidden_dims: tuple[int, ...] = (256, 128)
  noise_std: float = 0.0
  """Standard deviation of the noise added to the experts' actions in their rollouts (the labels stay their mean
  actions). A student cloned from noiseless rollouts fails under the action noise of its fine-tune
  (docs/training.md); 0 rolls out deterministically."""
  device: str = "cpu"
  out: str = "runs/student"
  seed: int = 0


def collect(checkpoint: str | Path, pairs: int, num_envs: int, device: str, noise_std: float = 0.0) -> tuple[torch.Tensor, torch.Tensor, dict]:
  """Rolls out an expert, stepping with its mean action plus Gaussian noise of `noise_std` (torch's global
  generator): its policy observations (pairs, dim), mean actions (pairs, 45), infos."""
  data = load_checkpoint(checkpoint)
  env = MyoDexEnv(env_cfg_from_infos(data["infos"], num_envs=num_envs, device=device))
  actor = load_policy(data, env, str(checkpoint))
  vec = RslRlVecEnv(env)
  obs = vec.reset()
  observations, actions = [], []
  with torch.inference_mode():
    for _ in range(math.ceil(pairs / num_envs)):
      action = actor(obs)
      observations.append(obs["policy"].clone())
      actions.append(action.clone())
      if noise_std > 0.0:
        action = action + noise_std * torch.randn_like(action)
      obs, _, _, _ = vec.step(action)
  return torch.cat(observations)[:pairs], torch.cat(actions)[:pairs], data["infos"]


def imitation_loss(actor: torch.nn.Module, obs: torch.Tensor, actions: torch.Tensor, batch_size: int) -> float:
  """Mean squared action error of `actor` over a data set, in batches."""
  total = 0.0
  with torch.no_grad():
    for start in range(0, len(obs), batch_size):
      o, a = obs[start : start + batch_size], actions[start : start + batch_size]
      total += float(((actor(TensorDict({"policy": o}, batch_size=[len(o)])) - a) ** 2).mean()) * len(o)
  return total / len(obs)


def distill(cfg: DistillCfg) -> tuple[Path, list[float]]:
  """Collects the experts' pairs, trains the student; returns its checkpoint and the loss before and per epoch."""
  if not cfg.experts:
    raise MyoDexError("distillation needs at least one expert checkpoint (--experts runs/a/latest.pt runs/b/latest.pt)")
  if cfg.pairs_per_expert < 1 or cfg.batch_size < 1 or cfg.epochs < 1:
    raise MyoDexError(
      f"pairs_per_expert {cfg.pairs_per_expert}, batch_size {cfg.batch_size} and epochs {cfg.epochs} must be positive"
    )
  check_noise_std(cfg.noise_std, zero="0 rolls out deterministically")
  torch.manual_seed(cfg.seed)
  sets = [collect(path, cfg.pairs_per_expert, cfg.num_envs, cfg.device, cfg.noise_std) for path in cfg.experts]
  dims = {int(o.shape[-1]) for o, _, _ in sets}
  if len(dims) != 1:
    raise MyoDexError(f"the experts' policy observations have sizes {sorted(dims)}; distil experts with one observation layout")
  obs = torch.cat([o for o, _, _ in sets])
  actions = torch.cat([a for _, a, _ in sets])
  first = sets[0][2]
  actor_cfg = {**first["actor_cfg"], "hidden_dims": list(cfg.hidden_dims)}
  obs_groups = {"actor": ["policy"]}
  student = build_actor(TensorDict({"policy": obs[:1]}, batch_size=[1]), actor_cfg, obs_groups, actions.shape[-1]).to(obs.device)
  student.train()
  student.update_normalization(TensorDict({"policy": obs}, batch_size=[len(obs)]))
  losses = [imitation_loss(student, obs, actions, cfg.batch_size)]
  optimizer = torch.optim.Adadelta(student.parameters(), lr=cfg.learning_rate)
  for epoch in range(cfg.epochs):
    order = torch.randperm(len(obs), device=obs.device)
    for start in range(0, len(obs), cfg.batch_size):
      batch = order[start : start + cfg.batch_size]
      loss = ((student(TensorDict({"policy": obs[batch]}, batch_size=[len(batch)])) - actions[batch]) ** 2).mean()
      optimizer.zero_grad()
      loss.backward()
      optimizer.step()
    losses.append(imitation_loss(student, obs, actions, cfg.batch_size))
    print(f"epoch {epoch + 1}/{cfg.epochs}  imitation loss {losses[-1]:.5f}", flush=True)
  tasks = [t for _, _, infos in sets for t in infos["tasks"]]
  infos = {
    "iteration": 0,
    "samples": len(obs),
    "wall_time": 0.0,
    "kind": "student",
    "tasks": tasks,
    "obs_dims": {"policy": int(obs.shape[-1])},
    "num_actions": int(actions.shape[-1]),
    "actor_cfg": actor_cfg,
    "obs_groups": obs_groups,
    "env": {**first["env"], "tasks": tasks},
    "experts": list(cfg.experts),
  }
  out = Path(cfg.out)
  out.mkdir(parents=True, exist_ok=True)
  path = atomic_save({"actor_state_dict": student.state_dict(), "iter": 0, "infos": infos}, out / "student.pt")
  atomic_write_text(out / "distill.json", json.dumps({"config": dataclasses.asdict(cfg), "losses": losses}, indent=2))
  return path, losses
