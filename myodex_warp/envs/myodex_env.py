"""The batched environment: N worlds, any mix of tasks of one family, one physics backend, task logic in torch.

The tasks' family names the robot (`sim/robots.py`): MyoDM's tasks the MyoHand (45 actions), the Adroit tasks
the Adroit (30 actions, TCDM's task definition, docs/adroit.md). One `step(actions)`:

1. maps the (nworld, nu) actions to controls (`mdp/actions.py`) as the robot's description says: for the
   MyoHand, clipped to [-1, 1], the 39 muscles get 1/(1 + exp(-5 (a − 0.5))) and the 6 arm actuators the raw
   value, which MuJoCo clamps to their ctrlrange (MyoSuite's BaseV0.step), or with `actions.arm = residual` the
   reference's arm pose plus the scaled action; for the Adroit mid + a × half of each ctrlrange (TCDM's);
2. runs 10 physics steps (one CUDA graph on the GPU) and refreshes the kinematics; a robot with
   `bias_compensation` (the Adroit) gets its bias force applied for them (`sim/applied_bias.py`);
3. computes the step context, termination, time-out, reward terms and metrics of the new state; worlds whose
   state became non-finite terminate, are counted, and get zero for every reward term but the termination;
4. resets the finished worlds to their own task's pre-grasp with their reference clock at zero (or, a
   `reference_starts` share of them, to a random reference frame with the clock there); an episode lasts its
   task's `TaskTable.episode_length` control steps;
5. returns the observations of the new (or reset) states. A world reset to the pre-grasp is in the same state
   at every reset (at rest with zero activation on the MyoHand, TCDM's start velocities on the Adroit), so its
   context rows are those of the context taken at the last `reset()`; with reference starts the context of the
   new states is computed from the physics state.

All of it is batched torch on zero-copy views of the physics state: no per-world Python and no host
synchronisation inside a step.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import torch

from myodex_warp.envs.config import EnvCfg, check_task_options
from myodex_warp.errors import MyoDexError
from myodex_warp.mdp import actions as action_lib
from myodex_warp.mdp import observations as obs_lib
from myodex_warp.mdp.context import StepContext, TaskTable, step_context, where_context
from myodex_warp.mdp.metrics import EpisodeMetrics
from myodex_warp.mdp.rewards import compute_rewards
from myodex_warp.mdp.terminations import object_lost
from myodex_warp.sim import mixed as mixed_lib
from myodex_warp.sim.physics import check_device, make_physics, resolve_backend
from myodex_warp.sim.robots import MYOHAND, get_robot
from myodex_warp.sim.scene import TaskScene, load_task
from myodex_warp.tasks import registry

NU = MYOHAND.nu
"""The MyoHand's 45 actions, which the MyoDM tasks take; an environment's own is `MyoDexEnv.num_actions`."""


WORLD_ORDERS = ("interleaved", "grouped")


def assign_worlds(ntask: int, num_envs: int, weights: tuple[float, ...] = (), order: str = "interleaved") -> np.ndarray:
  """The task index (num_envs,) of each world: shares by `weights` (largest remainder), tasks interleaved or
  grouped (`order`).

  Interleaving keeps every contiguous run of worlds a mix of tasks; grouping puts each task's worlds in one run.
  """
  if weights and len(weights) != ntask:
    raise MyoDexError(f"task_weights has {len(weights)} values for {ntask} tasks; give one weight per task or none")
  if order not in WORLD_ORDERS:
    raise MyoDexError(f"unknown world_order {order!r}; accepted: {', '.join(WORLD_ORDERS)}")
  w = np.asarray(weights if weights else [1.0] * ntask, dtype=np.float64)
  if np.any(w <= 0) or not np.all(np.isfinite(w)):
    raise MyoDexError(f"task_weights must be positive, got {list(weights)}")
  if num_envs < ntask:
    raise MyoDexError(f"num_envs {num_envs} is smaller than the number of tasks ({ntask}); every task needs a world")
  share = w / w.sum() * (num_envs - ntask)
  counts = 1 + np.floor(share).astype(int)
  counts[np.argsort(-(share - np.floor(share)), kind="stable")[: num_envs - counts.sum()]] += 1
  grouped = np.repeat(np.arange(ntask), counts)
  if order == "grouped":
    return grouped
  position = np.concatenate([(np.arange(c) + 0.5) / c for c in counts])
  return grouped[np.argsort(position, kind="stable")]


@dataclass
class StepResult:
  """What `MyoDexEnv.step` returns; every tensor has nworld rows."""

  obs: dict[str, torch.Tensor]
  """Observation groups: `policy` (nworld, dim) and `critic` (nworld, dim')."""
  reward: torch.Tensor
  terms: dict[str, torch.Tensor]
  """Each weighted reward term (nworld,)."""
  terminated: torch.Tensor
  time_out: torch.Tensor
  ctx: StepContext
  """The state the reward was computed on, before finished worlds were reset."""


class MyoDexEnv:
  """N worlds holding any mix of tasks of one family (see the module docstring for one step)."""

  def __init__(self, cfg: EnvCfg):
    self.cfg = cfg
    check_task_options(cfg)
    self.device = check_device(cfg.device)
    self.backend = resolve_backend(cfg.physics.backend, self.device)
    tasks = registry.resolve(cfg.tasks)
    self.family = registry.family_of(tasks)
    self.robot = get_robot(tasks[0].robot)
    self.num_actions = self.robot.nu
    self.scenes: list[TaskScene] = [load_task(t, cfg.cache_dir, cfg.pregrasp, cfg.mount) for t in tasks]
    self.task_names = tuple(s.name for s in self.scenes)
    self.num_envs = cfg.num_envs
    self.world_task_np = assign_worlds(len(self.scenes), cfg.num_envs, tuple(cfg.task_weights), cfg.world_order)
    self.mixed = mixed_lib.build_for_worlds(self.scenes, self.world_task_np, cfg.cache_dir)
    physics_device = self.device if self.backend == "warp" else "cpu"
    self.physics = make_physics(self.mixed, physics_device, cfg.physics)
    self.model = self.mixed.model
    self.object_body = self.mixed.object_body
    self.wrist_body = self.model.body(self.robot.palm_body).id
    points = [self.model.body(b).id for b in self.robot.point_bodies]
    self._point_bodies = torch.tensor(points, device=self.device) if points else None
    self._to_ctrl = action_lib.control_mapping(self.robot.control, self.model, self.device)
    vocabulary = tuple(t.name for t in registry.split(cfg.observations.vocabulary))
    missing = [n for n in self.task_names if n not in vocabulary]
    if missing:
      raise MyoDexError(
        f"tasks {missing} are not in the observation vocabulary {cfg.observations.vocabulary!r}; use all90 (MyoDM) or adroit43 (Adroit)"
      )
    self.vocab_size = len(vocabulary)
    self.table = TaskTable.build(self.scenes, vocabulary, self.device, cfg.targets, cfg.episode_length, cfg.physics.nsubstep)
    self.world_task = torch.tensor(self.world_task_np, device=self.device)
    self.step_count = torch.zeros(self.num_envs, dtype=torch.long, device=self.device)
    self.episode_length = self.table.episode_length[self.world_task]
    """(nworld,) each world's episode length in control steps."""
    frames = self.table.success_frames[self.world_task].float()
    self.metrics = EpisodeMetrics(self.num_envs, len(self.scenes), frames, self.device, self.table.hold_last)
    self.nonfinite_total = torch.zeros((), device=self.device)
    self._generator = torch.Generator(device=self.device)
    self._generator.manual_seed(cfg.seed)
    # Each world's pre-grasp, on the physics backend's device, gathered once rather than at every reset.
    self._qpos_init = self.table.qpos_init[self.world_task].to(physics_device)
    self._qvel_init = self.table.qvel_init[self.world_task].to(physics_device)
    # Whether each world's episode in progress started at the pre-grasp, as evaluation's do: only those count
    # in the episode metrics, so that training's success stays comparable with `myodex eval`'s.
    self._from_pregrasp = torch.ones(self.num_envs, dtype=torch.bool, device=self.device)
    self.first_episodes_only = False
    """Whether only each world's first episode after `reset()` enters the metrics. An evaluation counts one
    episode a world: the episodes that restart in a world whose first ended early would each count again."""
    self._ended_once = torch.zeros(self.num_envs, dtype=torch.bool, device=self.device)
    # The reference frames a world may start at: from the pre-grasp's frame on (the frames before it are the
    # hand's approach, held beyond the hand test), each leaving at least one step of the episode.
    self._first_start_frame = self.table.pregrasp_frame[self.world_task]
    self._start_frames = torch.minimum(self.table.nframe[self.world_task], self.episode_length) - 1 - self._first_start_frame
    self.reset()

  @property
  def max_episode_length(self) -> int:
    """The longest episode of the batch's tasks, in control steps (every task's with a fixed `episode_length`)."""
    return int(self.table.episode_length.max())

  # Observations ---------------------------------------------------------------------------------------------

  def _context(self) -> StepContext:
    p = self.physics
    return step_context(
      self.table,
      self.world_task,
      self.step_count,
      self._on_device(p.qpos),
      self._on_device(p.qvel),
      self._on_device(p.act),
      self._on_device(p.xipos),
      self._on_device(p.ximat),
      self.object_body,
      self.wrist_body,
      self._point_bodies,
    )

  def _on_device(self, x: torch.Tensor) -> torch.Tensor:
    return x.to(self.device, non_blocking=True)

  def observe(self, ctx: StepContext) -> dict[str, torch.Tensor]:
    """The observation groups of the state `ctx` describes (with observation noise drawn anew)."""
    cfg = self.cfg.observations
    obj_pos = ctx.obj_pos
    if cfg.noise_mm > 0.0:
      noise = torch.randn(obj_pos.shape, generator=self._generator, device=self.device)
      obj_pos = obj_pos + noise * (cfg.noise_mm / 1000.0)
    o = obs_lib.ObsInput(ctx=ctx, obj_pos=obj_pos, cfg=cfg, vocab_size=self.vocab_size)
    policy = torch.nan_to_num(obs_lib.compute(cfg.policy, o))
    if not cfg.critic_extra:
      return {"policy": policy, "critic": policy}
    return {"policy": policy, "critic": torch.cat((policy, torch.nan_to_num(obs_lib.compute(cfg.critic_extra, o))), -1)}

  # Stepping -------------------------------------------------------------------------------------------------

  def actions_to_ctrl(self, actions: torch.Tensor) -> torch.Tensor:
    """The controls (nworld, nu) of actions (nworld, nu) for this control step, as the robot and `cfg.actions`
    map them."""
    ctrl = self._to_ctrl(actions)
    if self.cfg.actions.arm == "residual":
      # The arm's target is the reference's pose at the end of this control step, from the pre-grasp's frame on.
      frame = self.table.arm_frame(self.world_task, self.step_count + 1)
      arm = self.table.robot[self.world_task, frame, : self.robot.narm]
      ctrl = action_lib.residual_arm(ctrl, actions, arm, self.cfg.actions.arm_scale)
    return ctrl

  def reset(self, seed: int | None = None) -> dict[str, torch.Tensor]:
    """Resets every world to its task's pre-grasp (or, with `cfg.reference_starts`, some to reference frames) and
    returns the observations; `seed` reseeds the environment's randomness: observation noise and start frames."""
    if seed is not None:
      self._generator.manual_seed(seed)
    self._reset_worlds(torch.ones(self.num_envs, dtype=torch.bool, device=self.device))
    # Otherwise the steps of the cut-short episodes would count towards the first episode after the reset
    # (an evaluation at a second noise level would differ from the same evaluation run alone).
    self.metrics.discard()
    self._ended_once.zero_()
    # The reset context keeps a clock of its own: `step_count` is incremented in place.
    self._reset_ctx = dataclasses.replace(self._context(), step=self.step_count.clone())
    self.obs = self.observe(self._reset_ctx)
    return self.obs

  def _reset_worlds(self, mask: torch.Tensor) -> None:
    """Resets the worlds of `mask` (nworld,) to their task's pre-grasp or, a `cfg.reference_starts` share of
    them, to a random frame f of the reference (hand and object posed there, at rest) with the clock at f."""
    qpos, start = self._qpos_init, torch.zeros_like(self.step_count)
    if self.cfg.reference_starts > 0.0:
      uniform = torch.rand(2, self.num_envs, generator=self._generator, device=self.device)
      from_reference = uniform[0] < self.cfg.reference_starts
      frame = self._first_start_frame + (uniform[1] * self._start_frames).long()
      posed = self.table.qpos_ref[self.world_task, frame].to(qpos.device)
      qpos = torch.where(from_reference.to(qpos.device)[:, None], posed, qpos)
      start = torch.where(from_reference, frame, 0)
      self._from_pregrasp = torch.where(mask, ~from_reference, self._from_pregrasp)
    self.physics.set_state(mask.to(qpos.device), qpos, self._qvel_init)
    self.step_count = torch.where(mask, start, self.step_count)

  def step(self, actions: torch.Tensor) -> StepResult:
    if actions.shape != (self.num_envs, self.num_actions):
      raise MyoDexError(f"actions have shape {tuple(actions.shape)}, expected ({self.num_envs}, {self.num_actions})")
    self.physics.ctrl.copy_(self.actions_to_ctrl(actions.to(self.device)).to(self.physics.ctrl.device))
    self.physics.step()
    self.step_count += 1
    ctx = self._context()
    finite = ctx.finite
    nonfinite = ~finite
    terminated = object_lost(self.cfg.terminations, ctx) | nonfinite
    time_out = (self.step_count >= self.episode_length) & ~terminated
    reward, terms = compute_rewards(self.cfg.rewards, ctx, terminated)
    # A world whose physics blew up has NaN in every term; it keeps only its termination penalty.
    terms = {k: torch.where(finite, v, 0.0) if k != "termination" else v for k, v in terms.items()}
    reward = torch.where(finite, reward, terms["termination"] if "termination" in terms else 0.0)
    self.metrics.accumulate(ctx, finite)
    done = terminated | time_out
    self.metrics.finish(done, self.world_task, nonfinite, self._from_pregrasp & ~self._ended_once)
    if self.first_episodes_only:
      self._ended_once |= done
    self.nonfinite_total += nonfinite.sum()
    self._reset_worlds(done)
    # A world reset to the pre-grasp is in the state of the last `reset()`; one reset to a reference frame is
    # not, so with reference starts the new states' context is computed.
    reset_ctx = self._context() if self.cfg.reference_starts > 0.0 else self._reset_ctx
    self.obs = self.observe(where_context(done, reset_ctx, ctx))
    return StepResult(obs=self.obs, reward=reward, terms=terms, terminated=terminated, time_out=time_out, ctx=ctx)

  def pop_metrics(self, reduce: Callable[[torch.Tensor], torch.Tensor] | None = None) -> dict[str, dict[str, float]]:
    """Per-task means of the episodes finished since the last call (synchronises with the device); `reduce`
    sums the totals over processes (`EpisodeMetrics.pop`)."""
    return self.metrics.pop(self.task_names, reduce)

  @property
  def obs_dims(self) -> dict[str, int]:
    return {k: int(v.shape[-1]) for k, v in self.obs.items()}
