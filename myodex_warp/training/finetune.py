"""Fine-tuning a prior on one held-out task (the paper's Table 1 and 2 protocol).

The new run starts from the prior's actor and critic weights, observation normalisers included (the
optimizer starts fresh), and trains PPO as configured. A distilled student (`train/distill.py`) has no critic:
its fine-tune starts from its actor and a fresh critic, as a run from scratch initialises it
(`--ppo.critic-warmup`, `--ppo.freeze-actor-normalizer`). At the end `finetune.json` in the run directory holds:

  {"prior": "runs/prior/latest.pt", "task": "apple-lift",
   "solved_at": {"iteration": 12, "samples": 12288} or null,   first iteration with mean success >= solve_success
   "success_at": {"4096000": 0.85, ...},                       success of the first iteration at or past each
                                                               sample budget; null where the run stopped earlier
   "final": {"iteration": 40, "samples": 40960, "success": 0.9}}

These numbers are training's, from stochastic episodes. The run also writes a checkpoint at the first iteration
at or past each budget, and `myodex eval` of the run's checkpoints measures the deterministic policy's S there
and its samples to solve (`myodex_warp.training.evaluate.mark_first_solved`).
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path

import torch
from rsl_rl.runners import OnPolicyRunner

from myodex_warp.envs.myodex_env import MyoDexEnv
from myodex_warp.errors import MyoDexError
from myodex_warp.files import atomic_write_text
from myodex_warp.sim.assets import PROJECT_ROOT
from myodex_warp.tasks import registry
from myodex_warp.training.config import TrainCfg
from myodex_warp.training.runner import (
  METRICS,
  Prior,
  RunResult,
  check_sizes,
  load_checkpoint,
  read_jsonl,
  train,
)

SHIPPED_PRIOR = PROJECT_ROOT / "assets" / "priors" / "pretrain14" / "latest.pt"
"""The pretrain14 prior that ships with the project (`assets/priors/pretrain14/README.md` says how it was trained
and what `myodex eval` measures of it), the default `--prior`."""

PAPER_ITERATION = 4096
"""Samples per iteration of the paper, to express its budgets of 1k, 2k and 3k iterations in samples."""


def _paper_budgets() -> tuple[int, ...]:
  return tuple(k * 1000 * PAPER_ITERATION for k in (1, 2, 3))


@dataclass
class FinetuneCfg(TrainCfg):
  """A PPO run on one task that starts from a prior checkpoint."""

  prior: str = str(SHIPPED_PRIOR)
  """The prior's checkpoint (`runs/<prior>/latest.pt`); by default the one that ships with the project."""
  budgets: tuple[int, ...] = field(default_factory=_paper_budgets)
  """Sample budgets at which success is recorded (default: the paper's 1k, 2k and 3k iterations) and a checkpoint
  is written, for `myodex eval` to score the policy there."""
  solve_success: float = 0.8
  noise_std: float = 0.0
  """The action noise's standard deviation (every action) the fine-tune starts from; 0 keeps the prior's. A prior
  whose deterministic policy has parted from its sampled one (docs/training.md) explores with less noise."""


def check_noise_std(noise_std: float, zero: str = "0 keeps the prior's") -> None:
  """MyoDexError unless `noise_std` is a standard deviation (> 0) or 0, whose meaning `zero` tells."""
  if not (noise_std >= 0.0 and math.isfinite(noise_std)):
    raise MyoDexError(f"noise_std {noise_std} is not a standard deviation; give one >= 0 ({zero})")


def load_prior(path: str | Path, noise_std: float = 0.0) -> Prior:
  """A `prior` hook for `train` that copies the checkpoint's actor and critic (with normalisers) into the runner,
  the actor alone for a student, and then, where `noise_std` > 0, sets the actor's action noise to that standard
  deviation."""
  check_noise_std(noise_std)
  data = load_checkpoint(path)

  def apply(runner: OnPolicyRunner, env: MyoDexEnv) -> None:
    check_sizes(data["infos"], env.obs_dims, f"prior {path}", env.num_actions)
    runner.alg.load(data, {"actor": True, "critic": has_critic(data)}, strict=True)
    if noise_std > 0.0:
      set_noise_std(runner.alg.actor, noise_std)

  return apply


def has_critic(data: dict) -> bool:
  """Whether a checkpoint holds a critic to start from: a PPO run's does, a distilled student's (`kind`
  `student`) does not, and its fine-tune learns the values of its returns with a fresh one."""
  return "critic_state_dict" in data


def set_noise_std(actor: torch.nn.Module, std: float) -> None:
  """Sets the Gaussian action noise of an actor to `std` in every action; the project's actors keep it as a
  log-std (`training.config`'s `std_type: "log"`)."""
  with torch.no_grad():
    actor.distribution.log_std_param.fill_(math.log(std))


def solve_summary(records: list[dict], budgets: tuple[int, ...], solve_success: float) -> dict:
  """`solved_at`, `success_at` and `final` of finetune.json from metrics.jsonl records."""
  scored = [r for r in records if r["mean_success"] is not None]
  solved = next((r for r in scored if r["mean_success"] >= solve_success), None)
  success_at = {}
  for budget in budgets:
    reached = next((r for r in scored if r["samples"] >= budget), None)
    success_at[str(budget)] = None if reached is None else reached["mean_success"]
  last = records[-1] if records else {"iteration": 0, "samples": 0, "mean_success": None}
  return {
    "solved_at": None if solved is None else {"iteration": solved["iteration"], "samples": solved["samples"]},
    "success_at": success_at,
    "final": {"iteration": last["iteration"], "samples": last["samples"], "success": last["mean_success"]},
  }


def finetune(cfg: FinetuneCfg) -> tuple[RunResult, dict]:
  """Fine-tunes `cfg.prior` on the single task of `cfg.env.tasks`; returns the run and the finetune.json content
  (empty in the processes other than process 0 of a torchrun)."""
  if not cfg.prior and not cfg.resume:
    raise MyoDexError("fine-tuning needs --prior CHECKPOINT (e.g. runs/<prior run>/latest.pt)")
  tasks = registry.resolve(cfg.env.tasks)
  if len(tasks) != 1:
    raise MyoDexError(f"fine-tuning takes one task; env.tasks {list(cfg.env.tasks)} names {len(tasks)}")
  result = train(cfg, prior=load_prior(cfg.prior, cfg.noise_std) if cfg.prior else None, budgets=tuple(cfg.budgets))
  if not result.processes.main:
    # Under torchrun process 0 alone writes the run directory, this summary included.
    return result, {}
  records = read_jsonl(result.run_dir / METRICS)
  summary = {"prior": cfg.prior, "task": tasks[0].name, **solve_summary(records, tuple(cfg.budgets), cfg.solve_success)}
  atomic_write_text(result.run_dir / "finetune.json", json.dumps(summary, indent=2))
  return result, summary
