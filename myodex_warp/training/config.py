"""Training configuration: PPO hyperparameters, the run loop and the environment, with presets.

Every configuration is a dataclass built by a factory function, so that each script gets fresh instances and
every field is a command-line flag (`tyro`). Progress is counted in iterations and in environment samples:
one iteration collects `num_envs × num_steps_per_env` samples. `docs/training.md` maps the paper's Table A.1
onto these fields.
"""

from __future__ import annotations

import argparse
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import TypeVar

import tyro

from myodex_warp import distributed
from myodex_warp.envs.config import EnvCfg, check_task_options, env_cfg
from myodex_warp.errors import MyoDexError, unknown_value
from myodex_warp.sim.physics import PhysicsCfg, check_device
from myodex_warp.tasks import registry

KINDS = ("prior", "expert", "finetune")
SCHEDULES = ("fixed", "adaptive")
UPDATE_PRECISIONS = ("fp32", "tf32", "bf16")


@dataclass
class PpoCfg:
  """rsl-rl PPO hyperparameters and the actor/critic networks."""

  gamma: float = 0.95
  lam: float = 0.95
  clip_param: float = 0.2
  value_loss_coef: float = 0.5
  entropy_coef: float = 0.001
  num_learning_epochs: int = 5
  num_mini_batches: int = 16
  learning_rate: float = 1e-5
  schedule: str = "fixed"
  """`fixed` or `adaptive` (rsl-rl scales the rate to keep the KL near `desired_kl`)."""
  desired_kl: float = 0.01
  max_grad_norm: float = 1.0
  init_noise_std: float = 0.2
  """Initial action standard deviation; the paper's initial log-std −1.6 is exp(−1.6) ≈ 0.2."""
  actor_hidden_dims: tuple[int, ...] = (256, 128)
  critic_hidden_dims: tuple[int, ...] = (256, 128)
  activation: str = "elu"
  obs_normalization: bool = True
  """Empirical normalisation of the actor's and the critic's observations."""
  critic_warmup: int = 0
  """Iterations at the run's start whose updates train the critic alone, the actor as the run starts it. A
  distilled student's critic starts fresh, and PPO on a fresh critic's advantages undoes what the student
  learned; these iterations let the critic learn the student's values first (docs/training.md)."""
  critic_warmup_learning_rate: float | None = None
  """The learning rate of the warm-up's updates (None: `learning_rate`). The actor's updates then start from
  `learning_rate`: a fine-tune at low action noise keeps what its prior holds only at a small rate (1e-5), at
  which a fresh critic hardly learns (docs/training.md)."""
  freeze_actor_normalizer: bool = False
  """Keep the actor's observation normaliser as the run starts it (a prior's), the critic's still updated. A
  multi-task policy's normaliser holds the statistics of all its tasks; refitting it to one task's observations
  moves the inputs its weights were trained on (docs/training.md)."""
  update_precision: str = "fp32"
  """Arithmetic of the PPO update: `fp32`; `tf32` (TensorFloat-32 matmuls on CUDA, during the update only, so
  the environment's torch terms keep full float32); `bf16` (rsl-rl's mixed precision: bfloat16 autocast of the
  update's forward pass and loss). Collection always runs in float32."""


@dataclass
class RunnerCfg:
  """The training loop: rollout length, budget, checkpoints and logging."""

  num_steps_per_env: int = 128
  max_iterations: int = 100
  """Total iterations of the run (a resumed run continues up to this number)."""
  max_samples: int = 0
  """Total environment samples; when positive it replaces `max_iterations` (rounded up to whole iterations)."""
  save_interval: int = 50
  """Iterations between checkpoints; one is always written at the end."""
  log_root: str = "runs"
  run_name: str = ""
  """Name of the run directory under `log_root` (empty: `<kind>_<time stamp>`)."""
  logger: str = "tensorboard"


@dataclass
class TrainCfg:
  """One PPO run: environment, algorithm, loop."""

  env: EnvCfg = field(default_factory=EnvCfg)
  ppo: PpoCfg = field(default_factory=PpoCfg)
  runner: RunnerCfg = field(default_factory=RunnerCfg)
  kind: str = "prior"
  """What the run trains, recorded for evaluation: `prior` (multi-task), `expert` (single task), `finetune`."""
  resume: str | None = None
  """Continue a stopped run: `latest` (newest run under `log_root`), a run directory or a checkpoint file."""
  seed: int = 0
  """Seeds torch and the environment (overrides `env.seed`)."""
  device: str | None = None
  """`cpu`, `cuda` or `cuda:N`; overrides `env.device` when given."""
  preset: str = ""
  """The preset (PRESETS) whose defaults the run started from, which `--preset` chooses; recorded so that a
  run's settings read as changes to it (`myodex study`). Empty: none."""


def samples_per_iteration(cfg: TrainCfg, processes: int = 1) -> int:
  """Samples of one iteration over `processes` processes (torchrun), each stepping `env.num_envs` worlds."""
  return cfg.env.num_envs * cfg.runner.num_steps_per_env * processes


def total_iterations(cfg: TrainCfg, processes: int = 1) -> int:
  """The run's iteration budget: `max_samples` rounded up to whole iterations when set, else `max_iterations`."""
  if cfg.runner.max_samples > 0:
    return math.ceil(cfg.runner.max_samples / samples_per_iteration(cfg, processes))
  return cfg.runner.max_iterations


def check(cfg: TrainCfg) -> None:
  """Raises MyoDexError for values the runner cannot use, before a run directory is written."""
  if cfg.kind not in KINDS:
    raise unknown_value("run kind", cfg.kind, KINDS)
  if cfg.ppo.schedule not in SCHEDULES:
    raise unknown_value("learning-rate schedule", cfg.ppo.schedule, SCHEDULES)
  if cfg.ppo.update_precision not in UPDATE_PRECISIONS:
    raise unknown_value("update precision", cfg.ppo.update_precision, UPDATE_PRECISIONS)
  positive = {
    "env.num_envs": cfg.env.num_envs,
    "runner.num_steps_per_env": cfg.runner.num_steps_per_env,
    "runner.save_interval": cfg.runner.save_interval,
    "ppo.num_learning_epochs": cfg.ppo.num_learning_epochs,
    "ppo.num_mini_batches": cfg.ppo.num_mini_batches,
  }
  for name, value in positive.items():
    if value < 1:
      raise MyoDexError(f"{name} is {value}; it must be a positive integer")
  if cfg.ppo.critic_warmup < 0:
    raise MyoDexError(f"ppo.critic_warmup is {cfg.ppo.critic_warmup}; give a number of iterations >= 0 (0: none)")
  rate = cfg.ppo.critic_warmup_learning_rate
  if rate is not None and not (rate > 0.0 and math.isfinite(rate)):
    raise MyoDexError(f"ppo.critic_warmup_learning_rate is {rate}; give a learning rate > 0, or None for ppo.learning_rate")
  if rate is not None and cfg.ppo.critic_warmup == 0:
    raise MyoDexError(f"ppo.critic_warmup_learning_rate {rate} is the rate of a warm-up, and ppo.critic_warmup is 0; give both")
  if cfg.runner.max_samples <= 0 and cfg.runner.max_iterations < 1:
    raise MyoDexError(f"runner.max_iterations is {cfg.runner.max_iterations}; give a positive number or runner.max_samples")
  if samples_per_iteration(cfg) < cfg.ppo.num_mini_batches:
    raise MyoDexError(
      f"ppo.num_mini_batches is {cfg.ppo.num_mini_batches} but one iteration holds only {samples_per_iteration(cfg)} "
      "samples (env.num_envs × runner.num_steps_per_env); use at most that many"
    )
  # The environment checks these too, but only after the run directory exists; a bad device or task name
  # would leave a run behind that holds a config and nothing else.
  check_device(cfg.env.device)
  check_task_options(cfg.env)
  registry.resolve(cfg.env.tasks)


def resolved(cfg: TrainCfg) -> TrainCfg:
  """Applies the top-level `device` and `seed` to the environment and checks the result."""
  if cfg.device is not None:
    cfg.env.device = cfg.device
  cfg.env.seed = cfg.seed
  check(cfg)
  return cfg


def rsl_rl_cfg(cfg: TrainCfg) -> dict:
  """The `train_cfg` dict of rsl-rl 5.x's OnPolicyRunner for `cfg`."""
  ppo = cfg.ppo

  def model(hidden_dims: tuple[int, ...], distribution: dict | None) -> dict:
    return {
      "class_name": "rsl_rl.models.MLPModel",
      "hidden_dims": list(hidden_dims),
      "activation": ppo.activation,
      "obs_normalization": ppo.obs_normalization,
      "distribution_cfg": distribution,
    }

  gaussian = {"class_name": "rsl_rl.modules.GaussianDistribution", "init_std": ppo.init_noise_std, "std_type": "log"}
  return {
    "num_steps_per_env": cfg.runner.num_steps_per_env,
    "save_interval": cfg.runner.save_interval,
    "logger": cfg.runner.logger,
    "run_name": cfg.runner.run_name,
    "obs_groups": {"actor": ["policy"], "critic": ["critic"]},
    "actor": model(ppo.actor_hidden_dims, gaussian),
    "critic": model(ppo.critic_hidden_dims, None),
    "algorithm": {
      "class_name": "rsl_rl.algorithms.PPO",
      "num_learning_epochs": ppo.num_learning_epochs,
      "num_mini_batches": ppo.num_mini_batches,
      "clip_param": ppo.clip_param,
      "gamma": ppo.gamma,
      "lam": ppo.lam,
      "value_loss_coef": ppo.value_loss_coef,
      "entropy_coef": ppo.entropy_coef,
      "learning_rate": ppo.learning_rate,
      "max_grad_norm": ppo.max_grad_norm,
      "schedule": ppo.schedule,
      "desired_kl": ppo.desired_kl,
      "use_mixed_precision": ppo.update_precision == "bf16",
    },
  }


# Presets ------------------------------------------------------------------------------------------------------


def paper_preset(tasks: Sequence[str] = ("pretrain14",)) -> TrainCfg:
  """Table A.1 on rsl-rl: 32 worlds × 128 steps = 4096 samples per iteration, 16 mini-batches of 256, lr 1e-5.

  12.5k iterations (51.2 M samples) is the paper's prior; the budget here is the same.
  """
  return TrainCfg(
    env=env_cfg(tasks=tuple(tasks), num_envs=32),
    ppo=PpoCfg(),
    runner=RunnerCfg(num_steps_per_env=128, max_iterations=12_500, save_interval=500),
    preset="paper",
  )


def gpu_preset(tasks: Sequence[str] = ("pretrain14",)) -> TrainCfg:
  """Thousands of worlds on one GPU: 4096 worlds × 24 steps, adaptive lr 3e-4, 4 mini-batches.

  Chosen by analogy with massively parallel legged-robot PPO. The physics trades exactness for speed where
  `myodex parity` found the task metrics unchanged within noise (docs/performance.md):
  - Convex collision runs 16 GJK/EPA iterations instead of the model's 35, and each task's worlds are
    contiguous: 7 % more env throughput on pretrain14. `--env.physics.ccd-iterations 35` restores MyoSuite's.
  - One contact per convex pair (`multiccd` off, as MuJoCo computed in 2023) is 21 % faster again. The
    wineglass and the scissors keep several (`multiccd_objects`): with one, the wineglass rests 7-9 mm elsewhere
    on the table and the scissors' success rises beyond noise. Their worlds step as a group of their own.
    `--env.physics.multiccd` gives every object several again.
  - The buffers are sized from training's own states: 64 contacts a world (the batch's total is what counts)
    and 480 constraint rows, 960 in the worlds of several contacts, whose grasps late in training needed more
    than 480. The reference grasps of pretrain14 need up to 430 and 614 rows (`myodex buffers`), some
    fine-tuning tasks more. Results do not depend on the buffers while nothing overflows, which training
    checks every iteration; `metrics.jsonl` records the most each iteration needed (`buffers`).
  On one H200 at 32000 worlds × 25 steps (`--env.num-envs 32000 --runner.num-steps-per-env 25`) the budget of
  51.2 M samples, the paper's, took 14.2 min with rows at 480 for every world; on one H100 with these buffers
  it took 844 s of training, 14.65 min with startup, with nothing overflowing. The two groups step one after
  the other, as in that run; `--env.physics.concurrent-groups` steps them side by side (docs/performance.md).
  It does not solve pretrain14 by itself: with the recipe study's flags on top, S 0.20 after 2.9 M samples and
  0.21 by 10 M, none solved; the flags and stages that solved two experts are in docs/training.md ("The recipe
  study"), and become this preset once they solve pretrain14. A checkpoint every 10 iterations bounds
  what a crash loses to about 25 s of training at 4096 worlds and 2 minutes at 32000, whose whole budget is 64
  iterations; each checkpoint is 2.5 MB.
  """
  physics = PhysicsCfg(
    ccd_iterations=16,
    nconmax=64,
    njmax=480,
    multiccd=False,
    multiccd_objects=("wineglass", "scissors"),
    multiccd_njmax=960,
  )
  return TrainCfg(
    env=env_cfg(tasks=tuple(tasks), num_envs=4096, device="cuda", world_order="grouped", physics=physics),
    ppo=PpoCfg(learning_rate=3e-4, schedule="adaptive", num_mini_batches=4),
    runner=RunnerCfg(num_steps_per_env=24, max_samples=51_200_000, save_interval=10),
    preset="gpu",
  )


def cpu_preset(tasks: Sequence[str] = ("pretrain14",)) -> TrainCfg:
  """The README's main job: 32 worlds × 32 steps on the MuJoCo C backend, 100k samples, about 7 minutes on 2 cores.

  Measured on 2 idle cores (docs/training.md): 260-300 samples/s with learning, since the muscles grip (before
  the muscle mapping was fixed the hand stayed open and the job ran at 950), so 100k samples (98 iterations) fit
  in 10 minutes with startup even at two thirds of that pace.
  """
  return TrainCfg(
    env=env_cfg(tasks=tuple(tasks), num_envs=32, device="cpu"),
    ppo=PpoCfg(learning_rate=1e-3, schedule="adaptive", num_mini_batches=4),
    runner=RunnerCfg(num_steps_per_env=32, max_samples=100_000, save_interval=25),
    preset="cpu",
  )


PRESETS: dict[str, Callable[[Sequence[str]], TrainCfg]] = {"paper": paper_preset, "gpu": gpu_preset, "cpu": cpu_preset}

C = TypeVar("C", bound=TrainCfg)


def parse_cli(
  tasks: Sequence[str], kind: str, argv: Sequence[str] | None = None, cfg_type: type[C] = TrainCfg, description: str = ""
) -> C:
  """Builds a training config from the command line: `--preset paper|gpu|cpu` picks the defaults (cpu),
  every other field is a flag of `cfg_type` (`--env.num-envs 4096`, `--device cuda`).

  The defaults of the environment are those of the family of the tasks the command line names (`--env.tasks`,
  or the tasks of `--learners`; `tasks` without either): `--env.tasks adroit_pretrain14` trains with TCDM's task
  definition (`envs.config.env_cfg`), and every field stays a flag over it."""
  pre = argparse.ArgumentParser(add_help=False)
  pre.add_argument("--preset", default="cpu")
  known, rest = pre.parse_known_args(argv)
  if known.preset not in PRESETS:
    raise unknown_value("preset", known.preset, PRESETS)
  base = PRESETS[known.preset](named_tasks(rest) or tasks)
  base.kind = kind
  default = cfg_type(**{f: getattr(base, f) for f in TrainCfg.__dataclass_fields__})
  return tyro.cli(cfg_type, default=default, args=rest, description=description)


def named_tasks(argv: Sequence[str]) -> tuple[str, ...]:
  """The tasks a training command line names, whose family gives the environment's defaults: `--env.tasks`, else
  the tasks of `--learners` (`task` or `task=prior`); empty when it names none."""
  peek = argparse.ArgumentParser(add_help=False)
  peek.add_argument("--env.tasks", dest="tasks", nargs="*", default=())
  peek.add_argument("--learners", nargs="*", default=())
  known, _ = peek.parse_known_args(argv)
  return tuple(known.tasks) or tuple(entry.partition("=")[0] for entry in known.learners)


def run_script(main: Callable[[Sequence[str] | None], object]) -> None:
  """Runs a training script's `main`, showing a MyoDexError as one line instead of a traceback; a process
  that trained beside others (torchrun) leaves their group at the end."""
  try:
    main(None)
  except MyoDexError as error:
    raise SystemExit(f"error: {error}") from None
  distributed.stop()
