"""The rollout the exports show: the worlds of a task under a policy, recorded with `run_rollout`.

`myodex export-usd` and `myodex render` share its flags (`RecordedArgs`) and its recording (`record`): only
each world's qpos, act, target and errors come back from the device, and MuJoCo C redraws them on each world's
own task model (`Recorded.models`).
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np

from myodex_warp.envs.myodex_env import MyoDexEnv
from myodex_warp.training.rollout import PolicyArgs, RolloutEnvArgs, make_policy, rollout_env, run_rollout
from myodex_warp.errors import MyoDexError


@dataclass
class RecordedArgs(RolloutEnvArgs, PolicyArgs):
  """A rollout of a task: which worlds, which policy, which physics; the worlds are shared among the tasks of
  `--task`, and the target ghost shows the target that `--targets` defines."""

  worlds: int = 1
  """Worlds laid out side by side."""


@dataclass
class Recorded:
  """A recorded rollout; every array is indexed by step first, then world."""

  env: MyoDexEnv
  policy: str
  arrays: dict[str, np.ndarray]
  """`run_rollout`'s arrays: qpos, act, target (pos, quat), pos_err, done, reward."""

  @property
  def models(self) -> list[mujoco.MjModel]:
    """Each world's own task model, which MuJoCo C draws it with."""
    return [self.env.mixed.singles[o] for o in self.env.mixed.world_object]

  @property
  def fps(self) -> float:
    """Frames a second that play the control steps in real time: 50 for MyoDM's 0.02 s, 25 for the Adroit's."""
    return 1.0 / (self.env.model.opt.timestep * self.env.cfg.physics.nsubstep)

  @property
  def tasks(self) -> list[str]:
    """Each world's task name."""
    return [self.env.task_names[t] for t in self.env.world_task_np]


def record(args: RecordedArgs) -> Recorded:
  """Runs `args.policy` (or the checkpoint) for `args.steps` steps in `args.worlds` worlds and records them."""
  if args.worlds < 1:
    raise MyoDexError(f"--worlds must be at least 1, got {args.worlds}")
  if args.steps < 1:
    raise MyoDexError(f"--steps must be at least 1, got {args.steps}")
  env = rollout_env(args, args.worlds, args.policy_name)
  rec = run_rollout(env, make_policy(env, args.policy_name, seed=args.seed), args.steps)
  return Recorded(env=env, policy=args.policy_name, arrays=rec.arrays())
