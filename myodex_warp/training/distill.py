"""Behaviour-cloning student (the paper's baseline, SPEC §5): imitate single-task experts with one network.

Each expert checkpoint is rolled out on the tasks it was trained on, collecting `pairs_per_expert` (policy
observation, action) pairs; the action is the expert's mean, and the rollout steps with it or, with `noise_std`,
with Gaussian noise added to it, so that the student sees the states its own noise leads to (DART's noise
injection). A fresh actor (MLP `hidden_dims`, the experts' observation normalisation fitted on the collected
set) is trained with Adadelta on the mean squared error to the experts' actions. Each of `dagger_rounds` rounds
then rolls the student itself out on every expert's tasks (its mean action, plus the noise), labels the states
it reaches with the expert's mean action, adds `pairs_per_expert` such pairs per expert and trains `epochs`
more epochs on the whole set (DAgger), so that the student learns the way back from its own mistakes.

The student is saved as `<out>/student.pt` in the format of the PPO checkpoints' actor (kind `student`, no
critic), so `evaluate` loads it; `<out>/distill.json` records the imitation loss before training and after every
epoch, and per DAgger round the student's loss on the states it reached before it trained on them.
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
  dagger_rounds: int = 0
  """Rounds of DAgger after the cloning: the student's own rollouts, labelled by the experts (module docstring)."""
  device: str = "cpu"
  out: str = "runs/student"
  seed: int = 0


def collect(
  checkpoint: str | Path, pairs: int, num_envs: int, device: str, noise_std: float = 0.0, driver: torch.nn.Module | None = None
) -> tuple[torch.Tensor, torch.Tensor, dict]:
  """Rolls out on an expert's tasks, stepping with the mean action of `driver` (default: the expert itself) plus
  Gaussian noise of `noise_std` (torch's global generator): the policy observations (pairs, dim), the expert's
  mean actions in them (pairs, 45), the expert's infos."""
  data = load_checkpoint(checkpoint)
  env = MyoDexEnv(env_cfg_from_infos(data["infos"], num_envs=num_envs, device=device))
  actor = load_policy(data, env, str(checkpoint))
  vec = RslRlVecEnv(env)
  obs = vec.reset()
  observations, actions = [], []
  with torch.inference_mode():
    for _ in range(math.ceil(pairs / num_envs)):
      label = actor(obs)
      observations.append(obs["policy"].clone())
      actions.append(label.clone())
      action = label if driver is None else driver(obs)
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


def fit(student: torch.nn.Module, optimizer: torch.optim.Optimizer, obs: torch.Tensor, actions: torch.Tensor, cfg: DistillCfg) -> list[float]:
  """`cfg.epochs` epochs of the mean squared action error over the set in shuffled batches; the set's loss after
  each epoch."""
  student.train()
  losses = []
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
  return losses


def distill(cfg: DistillCfg) -> tuple[Path, list[float]]:
  """Collects the experts' pairs, trains the student; returns its checkpoint and the loss before and per epoch."""
  if not cfg.experts:
    raise MyoDexError("distillation needs at least one expert checkpoint (--experts runs/a/latest.pt runs/b/latest.pt)")
  if cfg.pairs_per_expert < 1 or cfg.batch_size < 1 or cfg.epochs < 1:
    raise MyoDexError(
      f"pairs_per_expert {cfg.pairs_per_expert}, batch_size {cfg.batch_size} and epochs {cfg.epochs} must be positive"
    )
  if cfg.dagger_rounds < 0:
    raise MyoDexError(f"dagger_rounds is {cfg.dagger_rounds}; give a number of rounds >= 0 (0: cloning alone)")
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
  # The normaliser is fitted on the experts' own states once; DAgger's rounds leave it, so that the weights the
  # earlier epochs trained keep their inputs.
  student.update_normalization(TensorDict({"policy": obs}, batch_size=[len(obs)]))
  losses = [imitation_loss(student, obs, actions, cfg.batch_size)]
  optimizer = torch.optim.Adadelta(student.parameters(), lr=cfg.learning_rate)
  losses += fit(student, optimizer, obs, actions, cfg)
  rounds = []
  for k in range(cfg.dagger_rounds):
    new = [collect(path, cfg.pairs_per_expert, cfg.num_envs, cfg.device, cfg.noise_std, driver=student) for path in cfg.experts]
    new_obs, new_actions = torch.cat([o for o, _, _ in new]), torch.cat([a for _, a, _ in new])
    rounds.append({"round": k + 1, "loss_on_its_states": imitation_loss(student, new_obs, new_actions, cfg.batch_size)})
    print(f"DAgger round {k + 1}/{cfg.dagger_rounds}: imitation loss on the student's states {rounds[-1]['loss_on_its_states']:.5f}", flush=True)
    obs, actions = torch.cat([obs, new_obs]), torch.cat([actions, new_actions])
    losses += fit(student, optimizer, obs, actions, cfg)
    rounds[-1]["pairs"] = len(obs)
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
  record = {"config": dataclasses.asdict(cfg), "losses": losses, "dagger": rounds}
  atomic_write_text(out / "distill.json", json.dumps(record, indent=2))
  return path, losses
