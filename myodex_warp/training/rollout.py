"""Rollouts of a policy in the batched environment, recorded per step and world.

`run_rollout` is the scripting and debugging entry point behind `myodex rollout`, the USD export and the
synergy recordings. A policy is `zero`, `random` (uniform in [-1, 1], seeded), a `.npy` file of actions
(nstep, nworld, nu) or (nstep, nu) (45 for the MyoHand, 30 for the Adroit), or a checkpoint (its deterministic
actor).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

from myodex_warp.envs.config import env_cfg
from myodex_warp.envs.myodex_env import MyoDexEnv
from myodex_warp.errors import MyoDexError
from myodex_warp.sim.physics import PhysicsCfg

Policy = Callable[[dict[str, torch.Tensor]], torch.Tensor]


def make_policy(env: MyoDexEnv, policy: str, actions: str | None = None, seed: int = 0) -> Policy:
  """The policy named by `policy` (zero, random or a checkpoint path), or the actions stored in `actions`.

  A checkpoint needs `env` on the arm mount and action mapping it was trained with (`rollout_env` builds it so),
  and warns when the env's targets are not the ones it was trained on.
  """
  n, nu = env.num_envs, env.num_actions
  if actions is not None:
    stored = np.load(actions)
    if stored.ndim == 2:
      stored = np.broadcast_to(stored[:, None], (stored.shape[0], n, stored.shape[1]))
    if stored.ndim != 3 or stored.shape[1:] != (n, nu):
      raise MyoDexError(f"actions file {actions} has shape {stored.shape}; expected (nstep, {n}, {nu}) or (nstep, {nu})")
    frames = iter(torch.tensor(np.ascontiguousarray(stored), dtype=torch.float32, device=env.device))

    def replay(_obs):
      try:
        return next(frames)
      except StopIteration:
        raise MyoDexError(f"actions file {actions} holds {stored.shape[0]} steps; ask for no more with --steps") from None

    return replay
  if policy == "zero":
    return lambda _obs: torch.zeros(n, nu, device=env.device)
  if policy == "random":
    generator = torch.Generator(device=env.device).manual_seed(seed)
    return lambda _obs: torch.rand(n, nu, generator=generator, device=env.device) * 2.0 - 1.0
  if Path(policy).suffix == ".pt":
    from tensordict import TensorDict

    from myodex_warp.training.evaluate import load_policy
    from myodex_warp.training.runner import env_cfg_from_infos, load_checkpoint, warn_other_targets

    data = load_checkpoint(policy)
    warn_other_targets(data["infos"], env.cfg.targets, f"checkpoint {policy}")
    # The policy's actions mean what they meant in training only on the mount it was trained on and under its
    # action mapping; every caller builds its env from the checkpoint (`rollout_env`, `env_cfg_from_infos`).
    trained = env_cfg_from_infos(data["infos"])
    if (env.cfg.mount, env.cfg.actions) != (trained.mount, trained.actions):
      raise MyoDexError(
        f"checkpoint {policy} was trained on the arm mount {trained.mount} with actions {trained.actions}, and the env "
        f"has {env.cfg.mount} with {env.cfg.actions}; build the env with rollout_env(args, num_envs, policy=checkpoint)"
      )
    actor = load_policy(data, env, policy)
    return lambda obs: actor(TensorDict(obs, batch_size=[n], device=env.device))
  raise MyoDexError(f"unknown policy {policy!r}; accepted: zero, random, or a checkpoint file (.pt)")


@dataclass
class Recording:
  """Per step (first axis) and world (second axis)."""

  reward: list[np.ndarray] = field(default_factory=list)
  terms: dict[str, list[np.ndarray]] = field(default_factory=dict)
  qpos: list[np.ndarray] = field(default_factory=list)
  act: list[np.ndarray] = field(default_factory=list)
  pos_err: list[np.ndarray] = field(default_factory=list)
  done: list[np.ndarray] = field(default_factory=list)
  target: list[np.ndarray] = field(default_factory=list)

  def arrays(self) -> dict[str, np.ndarray]:
    out = {k: np.stack(getattr(self, k)) for k in ("reward", "qpos", "act", "pos_err", "done", "target")}
    out.update({f"reward_{k}": np.stack(v) for k, v in self.terms.items()})
    return out


def run_rollout(env: MyoDexEnv, policy: Policy, steps: int) -> Recording:
  """Steps `env` `steps` times under `policy` and records what the state was after each step.

  qpos, act and target are those of the state the reward was computed on (before finished worlds reset):
  target is the reference object pose (nworld, 7) at that step.
  """
  rec = Recording()
  obs = env.obs
  for _ in range(steps):
    with torch.no_grad():
      actions = policy(obs)
    result = env.step(actions)
    ctx = result.ctx
    obs = result.obs
    rec.reward.append(result.reward.cpu().numpy())
    for name, value in result.terms.items():
      rec.terms.setdefault(name, []).append(value.cpu().numpy())
    rec.qpos.append(ctx.qpos.cpu().numpy())
    rec.act.append(ctx.act.cpu().numpy())
    rec.target.append(torch.cat((ctx.target_pos, ctx.target_quat), -1).cpu().numpy())
    rec.pos_err.append(ctx.pos_err.cpu().numpy())
    rec.done.append((result.terminated | result.time_out).cpu().numpy())
  return rec


def first_episodes(env: MyoDexEnv, policy: Policy) -> list[np.ndarray]:
  """Each world's muscle activations over its first episode from a reset: one `act: (T, na)` per world.

  T is the task's episode length unless the episode terminated early (object lost, or physics that blew up): then the
  activations stop at that step, since what follows belongs to the next episode.
  """
  env.reset()
  rec = run_rollout(env, policy, env.max_episode_length)
  act, done = np.stack(rec.act), np.stack(rec.done)  # (T, nworld, na), (T, nworld)
  # Every episode is done by its last step (time out), so argmax finds the first done step of each world.
  ends = done.argmax(axis=0) + 1
  return [act[: ends[w], w] for w in range(env.num_envs)]


@dataclass
class RolloutEnvArgs:
  """The environment a policy runs in, for the commands that record its rollouts (`myodex rollout`, `export-usd`)."""

  task: str = "cup-drink1"
  """Task name, MyoSuite id or split (comma-separated for a mix)."""
  steps: int = 75
  device: str = "cpu"
  physics: str = "auto"
  """auto, warp or mujoco."""
  seed: int = 0
  targets: str = ""
  """`reachable` or `myosuite` for the MyoDM tasks (EnvCfg.targets), `tcdm` for the Adroit tasks; empty: the
  family's default (`reachable`, `tcdm`)."""
  cache_dir: str | None = None


@dataclass
class PolicyArgs:
  """The policy a recording command runs: a checkpoint, or one of the policies without weights."""

  checkpoint: str | None = None
  """A policy checkpoint (.pt); overrides --policy."""
  policy: str = "zero"
  """zero or random, when no checkpoint is given (a checkpoint path also works here)."""

  @property
  def policy_name(self) -> str:
    """What `make_policy` runs: the checkpoint when one is given, else `policy`."""
    return self.checkpoint or self.policy


@dataclass
class RolloutArgs(RolloutEnvArgs, PolicyArgs):
  """Run a policy in the batched environment and write what happened per step and world to an .npz."""

  out: str = "rollout.npz"
  num_envs: int = 4
  actions: str | None = None
  """A .npy file of actions (nstep, num_envs, nu) or (nstep, nu), replayed instead of a policy."""


def rollout_env(args: RolloutEnvArgs, num_envs: int, policy: str = "") -> MyoDexEnv:
  """The environment of `args` with `num_envs` worlds. For a checkpoint `policy` (.pt) it is the one the checkpoint
  was trained in, as `myodex eval` builds it (`env_cfg_from_infos`: its arm mount, action mapping, observations
  and physics options, the task's own starts and early ends), on `args.task` with `args.physics`'s backend."""
  if Path(policy).suffix == ".pt":
    from myodex_warp.training.runner import env_cfg_from_infos, load_checkpoint

    base = env_cfg_from_infos(
      load_checkpoint(policy)["infos"], args.targets, tasks=(args.task,), num_envs=num_envs, device=args.device, seed=args.seed, cache_dir=args.cache_dir
    )
    return MyoDexEnv(dataclasses.replace(base, physics=dataclasses.replace(base.physics, backend=args.physics)))
  targets = {"targets": args.targets} if args.targets else {}
  cfg = env_cfg(tasks=(args.task,), num_envs=num_envs, device=args.device, seed=args.seed, cache_dir=args.cache_dir, physics=PhysicsCfg(backend=args.physics), **targets)
  return MyoDexEnv(cfg)


def main(args: RolloutArgs) -> Path:
  if args.steps < 1:
    raise MyoDexError(f"--steps must be at least 1, got {args.steps}")
  env = rollout_env(args, args.num_envs, args.policy_name)
  rec = run_rollout(env, make_policy(env, args.policy_name, args.actions, args.seed), args.steps)
  out = Path(args.out)
  out.parent.mkdir(parents=True, exist_ok=True)
  world_task = np.array([env.task_names[t] for t in env.world_task_np])
  np.savez_compressed(out, **rec.arrays(), world_task=world_task)
  print(f"wrote {out}: {args.steps} steps x {env.num_envs} worlds, mean reward {np.mean(rec.reward):.4f}")
  return out
