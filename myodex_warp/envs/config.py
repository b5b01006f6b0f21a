"""Configuration of the batched environment. Built by factory functions; every field is a CLI flag.

`EnvCfg()`'s defaults are the MyoDM tasks' (MyoSuite's task definition). `env_cfg(tasks=...)` gives the
defaults of the tasks' family: for the Adroit tasks TCDM's definition (`adroit_env_cfg`, docs/adroit.md).
"""

from __future__ import annotations

from dataclasses import dataclass, field

from myodex_warp.errors import MyoDexError, unknown_value
from myodex_warp.mdp.actions import ActionCfg
from myodex_warp.mdp.actions import check as check_actions
from myodex_warp.mdp.observations import ADROIT_TERMS, ObservationCfg
from myodex_warp.mdp.rewards import RewardCfg, tcdm_weights
from myodex_warp.mdp.terminations import TerminationCfg
from myodex_warp.sim import mount as mount_lib
from myodex_warp.sim.mount import MountCfg
from myodex_warp.sim.physics import PhysicsCfg
from myodex_warp.sim.scene import FAMILY_TARGETS
from myodex_warp.tasks import registry
from myodex_warp.tasks.tcdm import START_KEYS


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
  """Control steps per episode (1.5 s at 0.02 s); 0 gives each task its own (the Adroit tasks': TCDM's L − 1)."""
  device: str = "cpu"
  """`cpu`, `cuda` or `cuda:N`."""
  seed: int = 0
  targets: str = "reachable"
  """The object's target pose: `reachable` (its inertial frame's pose with the reference frame in the joints,
  which a perfect tracker meets) or `myosuite` (MyoSuite 2.12.2's literal comparison, which a perfect replay
  misses by 12-55 mm and about 2 rad). Rewards, terminations, metrics and observations all read it."""
  reference_starts: float = 0.0
  """Fraction of resets that start at a random frame f of the reference from the pre-grasp's frame on (the frames
  before it are the hand's approach), hand and object posed there at rest, with the reference clock at f
  (DeepMimic's reference-state initialisation); the others start at the
  pre-grasp. A training option: evaluation always starts at the pre-grasp, and only episodes that started there
  count in training's metrics."""
  pregrasp: str = "motion_planned"
  """Where the Adroit tasks start: the state of TCDM's `s_0` that PGDM starts from, `motion_planned`, or
  `initialized`. The MyoDM tasks have the one pre-grasp of their reference."""
  cache_dir: str | None = None
  """Asset cache directory (default: $MYODEX_WARP_CACHE or ~/.cache/myodex-warp)."""
  physics: PhysicsCfg = field(default_factory=PhysicsCfg)
  mount: MountCfg = field(default_factory=MountCfg)
  """The MyoHand's arm mount: MyoSuite's by default. Like the action mapping, a checkpoint records it and its
  evaluation steps the same mount; results name it."""
  actions: ActionCfg = field(default_factory=ActionCfg)
  observations: ObservationCfg = field(default_factory=ObservationCfg)
  rewards: RewardCfg = field(default_factory=RewardCfg)
  terminations: TerminationCfg = field(default_factory=TerminationCfg)


def check_task_options(cfg: EnvCfg) -> None:
  """Raises MyoDexError for tasks of several families, targets, an action mapping, a share of reference starts, a
  start state or an arm mount the env cannot use with them."""
  family = registry.family_of(registry.resolve(cfg.tasks))
  mount_lib.check(cfg.mount, family)
  if cfg.targets not in FAMILY_TARGETS[family]:
    raise unknown_value("targets", cfg.targets, FAMILY_TARGETS[family])
  check_actions(cfg.actions)
  if not 0.0 <= cfg.reference_starts <= 1.0:
    raise MyoDexError(f"reference_starts is {cfg.reference_starts}; give the fraction of resets in [0, 1]")
  if cfg.pregrasp not in START_KEYS:
    raise unknown_value("pregrasp", cfg.pregrasp, START_KEYS)
  if family == "adroit" and (cfg.reference_starts > 0.0 or cfg.actions.arm != "absolute"):
    raise MyoDexError(
      f"reference_starts {cfg.reference_starts} and actions.arm {cfg.actions.arm!r} need a reference of the hand's "
      "pose, which TCDM's trajectories of the Adroit tasks lack; use reference_starts 0 and actions.arm absolute"
    )


def adroit_env_cfg(**overrides) -> EnvCfg:
  """TCDM's task definition of the Adroit tasks (its `pgdm.yaml` and `ObjectMimic`), with `overrides`.

  Episodes of each task's L − 1 control steps at 25 Hz (the scene's 0.004 s × 10 physics steps) from PGDM's
  `motion_planned` start; reward 10·exp(-50 (‖Δp‖ + 0.1 φ/π)) + 2.5·lifted; the episode ends when the COM is
  0.25 m from its target (no hand test); TCDM's COM targets; the Adroit observation (`ADROIT_TERMS`) with the
  task code over `adroit43`. The action mapping (TCDM's ctrlrange) and the compensation of the hand's bias
  force are the Adroit's own (`sim/robots.py`).
  """
  defaults = dict(
    tasks=("adroit_pretrain14",),
    episode_length=0,
    targets="tcdm",
    pregrasp="motion_planned",
    rewards=RewardCfg(weights=tcdm_weights()),
    terminations=TerminationCfg(object_fail=0.25, hand_fail=0.0),
    observations=ObservationCfg(policy=ADROIT_TERMS, vocabulary="adroit43"),
  )
  return EnvCfg(**{**defaults, **overrides})


FAMILY_ENV_CFGS = {"myodm": EnvCfg, "adroit": adroit_env_cfg}
"""Each task family's EnvCfg factory: its task definition as defaults."""


def env_cfg(**overrides) -> EnvCfg:
  """A fresh EnvCfg of the family of `overrides["tasks"]` (MyoDM's without tasks), with the given top-level
  fields replaced."""
  family = registry.family_of(registry.resolve(overrides["tasks"])) if "tasks" in overrides else "myodm"
  return FAMILY_ENV_CFGS[family](**overrides)
