"""Configuration of the batched MyoDM environment. Built by factory functions; every field is a CLI flag."""

from __future__ import annotations

from dataclasses import dataclass, field

from myodex_warp.errors import MyoDexError, unknown_value
from myodex_warp.mdp.actions import ActionCfg
from myodex_warp.mdp.actions import check as check_actions
from myodex_warp.mdp.observations import ObservationCfg
from myodex_warp.mdp.rewards import RewardCfg
from myodex_warp.mdp.terminations import TerminationCfg
from myodex_warp.sim.physics import PhysicsCfg
from myodex_warp.sim.scene import TARGETS


@dataclass
class EnvCfg:
  """A batch of MyoDM worlds."""

  tasks: tuple[str, ...] = ("pretrain14",)
  """Task names, MyoSuite ids or split names; the worlds are shared among them."""
  task_weights: tuple[float, ...] = ()
  """Relative share of worlds per task (empty: equal shares)."""
  num_envs: int = 64
  """Number of worlds."""
  world_order: str = "interleaved"
  """`interleaved` (tasks alternate along the worlds) or `grouped` (each task's worlds contiguous). Results do
  not depend on it; on the GPU, neighbouring threads of the collision kernels then work on the same object."""
  episode_length: int = 75
  """Control steps per episode (1.5 s at 0.02 s)."""
  device: str = "cpu"
  """`cpu`, `cuda` or `cuda:N`."""
  seed: int = 0
  targets: str = "reachable"
  """The object's target pose: `reachable` (its inertial frame's pose with the reference frame in the joints,
  which a perfect tracker meets) or `myosuite` (MyoSuite 2.12.2's literal comparison, which a perfect replay
  misses by 12-55 mm and about 2 rad). Rewards, terminations, metrics and observations all read it."""
  reference_starts: float = 0.0
  """Fraction of resets that start at a random frame f of the reference, hand and object posed there at rest,
  with the reference clock at f (DeepMimic's reference-state initialisation); the others start at the
  pre-grasp. A training option: evaluation always starts at the pre-grasp, and only episodes that started there
  count in training's metrics."""
  cache_dir: str | None = None
  """Asset cache directory (default: $MYODEX_WARP_CACHE or ~/.cache/myodex-warp)."""
  physics: PhysicsCfg = field(default_factory=PhysicsCfg)
  actions: ActionCfg = field(default_factory=ActionCfg)
  observations: ObservationCfg = field(default_factory=ObservationCfg)
  rewards: RewardCfg = field(default_factory=RewardCfg)
  terminations: TerminationCfg = field(default_factory=TerminationCfg)


def check_task_options(cfg: EnvCfg) -> None:
  """Raises MyoDexError for targets, an action mapping or a share of reference starts the env cannot use."""
  if cfg.targets not in TARGETS:
    raise unknown_value("targets", cfg.targets, TARGETS)
  check_actions(cfg.actions)
  if not 0.0 <= cfg.reference_starts <= 1.0:
    raise MyoDexError(f"reference_starts is {cfg.reference_starts}; give the fraction of resets in [0, 1]")


def env_cfg(**overrides) -> EnvCfg:
  """A fresh EnvCfg with the given top-level fields replaced."""
  return EnvCfg(**overrides)
