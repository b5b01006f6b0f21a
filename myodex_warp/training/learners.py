"""Many independent single-task PPO learners in one process: one batch of worlds, a block of worlds per learner.

`LearnersCfg.learners` names the learners, each `<task>` (from scratch, an `expert` run) or
`<task>=<checkpoint>` (initialised from a prior's actor and critic with their normalisers, a `finetune` run, as
`myodex_warp.training.finetune` does); a split name expands to one learner per task (`heldout43=runs/prior/latest.pt`).
Every learner gets `env.num_envs` worlds; the environment holds all of them, each task's worlds contiguous
(`world_order="grouped"`), the learners of one task one after the other. `BatchedPPO` trains each learner on its
own worlds' samples with networks, Adam, normalisers and random streams of its own (docs/learners.md).

The group directory `<log_root>/<run_name>/` holds `config.json` (this LearnersCfg), `versions.json`, `.lock`
and one directory per learner, `<kind>_<task>/`, laid out as a single-task run of `myodex_warp.training.runner`
(its module docstring): `config.json` (the learner's own TrainCfg, or FinetuneCfg with its prior),
`versions.json`, `metrics.jsonl` with the same keys, `model_<it>.pt` and `latest.pt` in the same checkpoint
format and `infos`, `curve.png`, and for a learner with a prior `finetune.json`. `wall_time`, `collect_s`,
`update_s`, `overflowed` and `buffers` are the group's; `samples` and `samples_per_s` count the learner's own
worlds. No TensorBoard events are written. A learner's checkpoint also holds `generator_state`, its random
stream, which a resumed group continues.

Learner k's random stream is a `torch.Generator` seeded from (seed, task) (`learner_seed`): it initialises the
networks (rsl-rl's own initialisation, under that seed), draws the action noise and the mini-batch permutation.
A learner in a group therefore trains as the same learner alone, which tests/test_learners.py checks.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import time
import warnings
from contextlib import nullcontext
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

from myodex_warp.envs.config import EnvCfg
from myodex_warp.envs.myodex_env import MyoDexEnv, assign_worlds
from myodex_warp.errors import MyoDexError, unknown_value
from myodex_warp.files import atomic_write_text
from myodex_warp.mdp.metrics import EpisodeMetrics
from myodex_warp.sim.grasp_buffers import short_buffers
from myodex_warp.tasks import registry
from myodex_warp.training import config as cfg_lib
from myodex_warp.training.batched_ppo import BatchedPPO, StackedModel, template_models
from myodex_warp.training.config import TrainCfg
from myodex_warp.training.finetune import FinetuneCfg, _paper_budgets, check_noise_std, has_critic, solve_summary
from myodex_warp.training.runner import (
  LATEST,
  METRICS,
  Progress,
  _claim,
  _has_nan,
  _metrics_record,
  _new_run_dir,
  _record_resume,
  _truncate_metrics,
  append_jsonl,
  atomic_save,
  check_resumable,
  check_sizes,
  checkpoint_due,
  checkpoint_infos,
  from_dict,
  load_checkpoint,
  plot_curve,
  read_jsonl,
  versions,
)

@dataclass
class LearnersCfg(TrainCfg):
  """K single-task PPO learners side by side; `env.num_envs` is each learner's worlds, `env.tasks` is unused."""

  learners: tuple[str, ...] = ("cup-drink1",)
  """`<task>` (from scratch) or `<task>=<prior checkpoint>`; a split name gives one learner per task."""
  budgets: tuple[int, ...] = field(default_factory=_paper_budgets)
  """Sample budgets of the learners' finetune.json (as `train/finetune.py`), at which every learner, a scratch
  one too, writes a checkpoint for `myodex eval`."""
  solve_success: float = 0.8
  noise_std: float = 0.0
  """The action noise's standard deviation (every action) the learners with a prior start from; 0 keeps each
  prior's (as `train/finetune.py --noise-std`)."""


@dataclass(frozen=True)
class Learner:
  task: str
  prior: str = ""

  @property
  def kind(self) -> str:
    return "finetune" if self.prior else "expert"

  @property
  def name(self) -> str:
    """`<kind>_<task>`, the learner's run directory; a family's `/` (`adroit/cup-drink1`) becomes `_`."""
    return f"{self.kind}_{self.task.replace('/', '_')}"


def parse_learners(entries: tuple[str, ...]) -> list[Learner]:
  """The learners of `entries`, grouped by task in first-seen order (the worlds' order); a learner named twice
  is a MyoDexError."""
  found: list[Learner] = []
  for entry in entries:
    tasks, _, prior = entry.partition("=")
    for spec in registry.resolve(tasks):
      learner = Learner(spec.name, prior.strip())
      if any(f.name == learner.name for f in found):
        raise MyoDexError(f"learner {learner.name!r} is named twice in --learners {list(entries)}; each task takes one prior and one scratch learner")
      found.append(learner)
  if not found:
    raise MyoDexError("no learners given; pass --learners TASK [TASK=PRIOR.pt ...]")
  order = list(dict.fromkeys(learner.task for learner in found))
  return sorted(found, key=lambda learner: order.index(learner.task))


def learner_seed(seed: int, task: str) -> int:
  """A learner's generator seed from the run's seed and its task: stable across processes and group members."""
  return int.from_bytes(hashlib.sha256(f"{seed}/{task}".encode()).digest()[:8], "little") >> 1


def group_env_cfg(cfg: LearnersCfg, learners: list[Learner]) -> EnvCfg:
  """The environment of the whole group: every learner's `env.num_envs` worlds, each task's contiguous; the
  device and seed of `cfg.device` and `cfg.seed`, as a single run resolves them."""
  tasks = tuple(dict.fromkeys(learner.task for learner in learners))
  count = [sum(learner.task == task for learner in learners) for task in tasks]
  n = cfg.env.num_envs
  # assign_worlds gives each task one world plus its share of the rest: weights m·n − 1 give it m·n exactly.
  weights = () if len(set(count)) == 1 else tuple(float(m * n - 1) for m in count)
  device = cfg.device if cfg.device is not None else cfg.env.device
  env = dataclasses.replace(
    cfg.env, tasks=tasks, num_envs=n * len(learners), world_order="grouped", task_weights=weights, device=device, seed=cfg.seed
  )
  expected = np.repeat(np.arange(len(tasks)), np.asarray(count) * n)
  if weights and (min(weights) <= 0 or not np.array_equal(assign_worlds(len(tasks), env.num_envs, weights, "grouped"), expected)):
    raise MyoDexError(f"env.num_envs {n} cannot be split evenly among the learners; give at least 2 worlds per learner")
  return env


def learner_cfg(cfg: LearnersCfg, learner: Learner, group_dir: Path) -> TrainCfg:
  """The learner's own resolved config, recorded in its run directory: a single-task run of its `env.num_envs`
  worlds (MyoDexError for values a run cannot use)."""
  base = {f.name: getattr(cfg, f.name) for f in dataclasses.fields(TrainCfg)}
  base.update(
    env=dataclasses.replace(cfg.env, tasks=(learner.task,), task_weights=()),
    runner=dataclasses.replace(cfg.runner, log_root=str(group_dir), run_name=learner.name),
    kind=learner.kind,
    resume=None,
  )
  if learner.prior:
    return cfg_lib.resolved(FinetuneCfg(**base, prior=learner.prior, budgets=cfg.budgets, solve_success=cfg.solve_success, noise_std=cfg.noise_std))
  return cfg_lib.resolved(TrainCfg(**base))


class LearnerMetrics(EpisodeMetrics):
  """The environment's episode metrics per learner instead of per task (two learners may share a task)."""

  def __init__(self, world_learner: torch.Tensor, success_frames: torch.Tensor, device, hold_last: bool):
    super().__init__(world_learner.shape[0], int(world_learner.max()) + 1, success_frames, device, hold_last)
    self.world_learner = world_learner

  def finish(self, done: torch.Tensor, task: torch.Tensor, nonfinite: torch.Tensor, counted: torch.Tensor | None = None) -> None:
    super().finish(done, self.world_learner, nonfinite, counted)


class LearnerReturns:
  """Episode returns per learner, on the device (the runner's EpisodeReturns, one total per learner)."""

  def __init__(self, world_learner: torch.Tensor, k: int):
    self.world_learner = world_learner
    self.current = torch.zeros(world_learner.shape[0], device=world_learner.device)
    self.total = torch.zeros(k, device=world_learner.device)
    self.count = torch.zeros(k, device=world_learner.device)

  def add(self, rewards: torch.Tensor, dones: torch.Tensor) -> None:
    self.current += rewards
    done = dones.to(self.current.dtype)
    self.total.index_add_(0, self.world_learner, self.current * done)
    self.count.index_add_(0, self.world_learner, done)
    self.current *= 1.0 - done

  def pop(self) -> list[tuple[float | None, int]]:
    totals, counts = self.total.tolist(), [int(c) for c in self.count.tolist()]
    self.total.zero_()
    self.count.zero_()
    return [(t / c if c else None, c) for t, c in zip(totals, counts)]


def _resume_point(group_dir: Path, learners: list[Learner]) -> int:
  """The last iteration every learner has a checkpoint of (a group stopped between two learners' saves
  resumes from the one before)."""
  common = None
  for learner in learners:
    its = {int(p.stem.split("_")[1]) for p in (group_dir / learner.name).glob("model_*.pt")}
    common = its if common is None else common & its
  if not common:
    raise MyoDexError(f"resume {str(group_dir)!r}: no iteration with a checkpoint of every learner")
  return max(common)


def _resumed_group_cfg(cfg: LearnersCfg) -> tuple[LearnersCfg, Path]:
  group_dir = Path(cfg.resume)
  if not (group_dir / "config.json").is_file():
    raise MyoDexError(f"resume {cfg.resume!r}: not a learners group directory (no config.json); give the directory that holds the learners")
  saved = from_dict(LearnersCfg, json.loads((group_dir / "config.json").read_text()))
  saved.runner.max_iterations, saved.runner.max_samples = cfg.runner.max_iterations, cfg.runner.max_samples
  saved.device = cfg.device if cfg.device is not None else saved.env.device
  saved.resume = cfg.resume
  return saved, group_dir


@dataclass
class GroupResult:
  group_dir: Path
  run_dirs: dict[str, Path]
  """Each learner's run directory, by learner name."""
  progress: Progress


def _check_unused(group_dir: Path, learners: list[Learner]) -> None:
  """Refuses a group directory that holds a group already, or learners that already ran."""
  if (group_dir / "config.json").exists():
    raise MyoDexError(f"{str(group_dir)!r} already holds a group of learners; pass --resume {group_dir} or another --runner.run-name")
  taken = [str(group_dir / learner.name) for learner in learners if (group_dir / learner.name / LATEST).exists()]
  if taken:
    raise MyoDexError(f"run directories {taken} already hold runs; pass --resume {group_dir} or another --runner.run-name")


def _start_dirs(cfg: LearnersCfg, learners: list[Learner], cfgs: list[TrainCfg], group_dir: Path, device: str) -> None:
  """Writes the group's and every learner's config.json and versions.json (with the hardware of `device`)."""
  recorded = json.dumps(versions(device), indent=2)
  atomic_write_text(group_dir / "config.json", json.dumps(dataclasses.asdict(cfg), indent=2))
  atomic_write_text(group_dir / "versions.json", recorded)
  for learner, learner_c in zip(learners, cfgs):
    run_dir = group_dir / learner.name
    run_dir.mkdir(parents=True, exist_ok=True)
    atomic_write_text(run_dir / "config.json", json.dumps(dataclasses.asdict(learner_c), indent=2))
    atomic_write_text(run_dir / "versions.json", recorded)


def build_algorithm(cfg: TrainCfg, env: MyoDexEnv, seeds: list[int]) -> BatchedPPO:
  """BatchedPPO of len(seeds) learners of `env.num_envs / len(seeds)` worlds each, learner k initialised as
  rsl-rl initialises its networks under torch's seed `seeds[k]`, and drawing its noise from a generator of it."""
  k = len(seeds)
  train_cfg = cfg_lib.rsl_rl_cfg(cfg)
  models = []
  for seed in seeds:
    # rsl-rl initialises its layers from torch's global stream; each learner's from its own seed.
    with torch.random.fork_rng(devices=[]):
      torch.manual_seed(seed)
      models.append(template_models(env.obs, train_cfg["actor"], train_cfg["critic"], train_cfg["obs_groups"], env.num_actions))
  actor, critic = StackedModel(models[0][0], k, env.device), StackedModel(models[0][1], k, env.device)
  for i, (a, c) in enumerate(models):
    actor.load_state_dict(i, a.state_dict())
    critic.load_state_dict(i, c.state_dict())
  generators = [torch.Generator(device=env.device).manual_seed(seed) for seed in seeds]
  return BatchedPPO(actor, critic, cfg.ppo, generators, env.num_envs // k, cfg.runner.num_steps_per_env, env.obs)


def _load_start(
  alg: BatchedPPO, env: MyoDexEnv, learners: list[Learner], run_dirs: dict[str, Path], priors: dict, resume: bool, noise_std: float
) -> Progress:
  """Loads each learner's prior (a fresh group), its action noise set to `noise_std` where that is > 0, or its
  checkpoint of the common iteration (a resumed one)."""
  if not resume:
    for i, learner in enumerate(learners):
      if learner.prior:
        data = priors[learner.prior]
        check_sizes(data["infos"], env.obs_dims, f"prior {learner.prior}", env.num_actions)
        alg.load(i, data, optimizer=False, critic=has_critic(data))
        if noise_std > 0.0:
          with torch.no_grad():
            alg.actor.params["distribution.log_std_param"][i].fill_(math.log(noise_std))
    return Progress()
  group_dir = next(iter(run_dirs.values())).parent
  iteration = _resume_point(group_dir, learners)
  for i, learner in enumerate(learners):
    run_dir = run_dirs[learner.name]
    data = load_checkpoint(run_dir / f"model_{iteration}.pt")
    check_resumable(data, run_dir / f"model_{iteration}.pt")
    check_sizes(data["infos"], env.obs_dims, str(run_dir), env.num_actions)
    alg.load(i, data, optimizer=True)
    if "generator_state" in data:
      alg.generators[i].set_state(data["generator_state"])
    _truncate_metrics(run_dir / METRICS, iteration)
    _record_resume(run_dir, iteration, env.cfg.device)
  print(f"resuming {group_dir} at iteration {iteration}")
  return Progress(**{key: data["infos"][key] for key in ("iteration", "samples", "wall_time")})


def train_learners(cfg: LearnersCfg) -> GroupResult:
  """Trains (or resumes) every learner of `cfg` for the configured budget; see the module docstring."""
  if cfg.ppo.update_precision != "fp32":
    raise unknown_value("update precision of the learners", cfg.ppo.update_precision, ("fp32",))
  resume = bool(cfg.resume)
  if resume:
    cfg, group_dir = _resumed_group_cfg(cfg)
  learners = parse_learners(cfg.learners)
  # Checked before the group directory exists, so that a bad value leaves nothing behind.
  check_noise_std(cfg.noise_std)
  for learner in learners:
    learner_cfg(cfg, learner, Path(cfg.runner.log_root))
  env_cfg = group_env_cfg(cfg, learners)
  priors = {} if resume else {learner.prior: load_checkpoint(learner.prior) for learner in learners if learner.prior}
  if not resume:
    group_dir = _new_run_dir(cfg)
    _check_unused(group_dir, learners)
  lock = _claim(group_dir)
  run_dirs = {learner.name: group_dir / learner.name for learner in learners}
  cfgs = [learner_cfg(cfg, learner, group_dir) for learner in learners]
  if not resume:
    _start_dirs(cfg, learners, cfgs, group_dir, env_cfg.device)
  locks = [_claim(run_dirs[learner.name]) for learner in learners]

  k, n, steps = len(learners), cfg.env.num_envs, cfg.runner.num_steps_per_env
  env = MyoDexEnv(env_cfg)
  if env.backend == "warp":
    for message in short_buffers(env.scenes, env.world_task_np, cfg.env.physics):
      warnings.warn(message, stacklevel=2)
  world_learner = torch.arange(k, device=env.device).repeat_interleave(n)
  env.metrics = LearnerMetrics(world_learner, env.metrics.success_frames, env.device, env.metrics.hold_last)
  alg = build_algorithm(cfg, env, [learner_seed(cfg.seed, learner.task) for learner in learners])
  if cfg.ppo.freeze_actor_normalizer:
    # A prior's normaliser is what its weights were trained on; a learner from scratch has none to keep.
    alg.frozen_actor_normalizer = torch.tensor([bool(learner.prior) for learner in learners], device=env.device)
  progress = _load_start(alg, env, learners, run_dirs, priors, resume, cfg.noise_std)
  train_cfg = cfg_lib.rsl_rl_cfg(cfg)

  total = cfg_lib.total_iterations(cfg)
  per_learner = n * steps
  returns = LearnerReturns(world_learner, k)
  names = tuple(learner.name for learner in learners)
  obs = env.obs
  print(f"learners {group_dir}: {k} learners × {n} worlds × {steps} steps, {total} iterations")
  while progress.iteration < total:
    start = time.time()
    reward_sum = torch.zeros(k, device=env.device)
    nan_seen = torch.zeros((), dtype=torch.bool, device=env.device)
    with torch.inference_mode():
      for _ in range(steps):
        result = env.step(alg.act(obs))
        obs = result.obs
        nan_seen |= _has_nan(obs, result.reward)
        dones = result.terminated | result.time_out
        alg.process_env_step(result.reward, dones, result.time_out)
        returns.add(result.reward, dones)
        reward_sum += result.reward.view(k, n).mean(1)
      alg.compute_returns(obs)
    if bool(nan_seen):
      raise MyoDexError(f"the environment returned NaN observations or rewards in iteration {progress.iteration + 1}")
    collect_s = time.time() - start
    # As a single run's, the warm-up is the run's first iterations, counted from iteration 0 also when resumed.
    warming = alg.critic_only(cfg.ppo.critic_warmup_learning_rate) if progress.iteration < cfg.ppo.critic_warmup else nullcontext()
    with warming:
      alg.update()
    overflow = env.physics.overflow()
    metrics = env.metrics.pop(names)
    dt = time.time() - start
    progress.iteration += 1
    progress.samples += per_learner
    progress.wall_time += dt
    step_rewards = (reward_sum / steps).tolist()
    save = checkpoint_due(progress.iteration, progress.samples, per_learner, cfg.runner.save_interval, total, cfg.budgets)
    for i, (learner, learner_c, ret) in enumerate(zip(learners, cfgs, returns.pop())):
      run_dir = run_dirs[learner.name]
      task_metrics = {learner.task: metrics[learner.name]} if learner.name in metrics else {}
      record = _metrics_record(progress, dt, per_learner, ret, step_rewards[i], task_metrics, 1)
      record.update(collect_s=round(collect_s, 3), update_s=round(dt - collect_s, 3), overflowed=overflow.overflowed, buffers=overflow.counts())
      append_jsonl(run_dir / METRICS, record)
      if save:
        infos = {**checkpoint_infos(learner_c, env, progress, train_cfg["actor"], train_cfg["obs_groups"]), "tasks": [learner.task]}
        data = {**alg.save(i), "iter": progress.iteration, "infos": infos, "generator_state": alg.generators[i].get_state()}
        atomic_save(data, run_dir / f"model_{progress.iteration}.pt")
        atomic_save(data, run_dir / LATEST)
    success = [row["success"] for row in metrics.values()]
    # An iteration in which no learner's episode ended has no success to average.
    mean_success = f"{sum(success) / len(success):.3f} (mean over {len(success)} learners)" if success else "- (no episode ended)"
    print(
      f"it {progress.iteration}/{total}  {k} learners  {k * per_learner / dt:.0f} samples/s  success {mean_success}  "
      f"t {progress.wall_time:.0f}s" + ("  physics buffers overflowed" if overflow.overflowed else ""),
      flush=True,
    )
  for learner in learners:
    plot_curve(run_dirs[learner.name])
    if learner.prior:
      summary = solve_summary(read_jsonl(run_dirs[learner.name] / METRICS), tuple(cfg.budgets), cfg.solve_success)
      atomic_write_text(run_dirs[learner.name] / "finetune.json", json.dumps({"prior": learner.prior, "task": learner.task, **summary}, indent=2))
  for held in locks:
    held.close()
  lock.close()
  return GroupResult(group_dir=group_dir, run_dirs=run_dirs, progress=progress)
