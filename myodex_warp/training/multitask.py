"""The multi-task PPO run (MyoDex's prior, `train/multitask.py`), from scratch or from a checkpoint's weights.

With `prior` the run starts from that checkpoint's actor, and its critic where it has one, normalisers
included, as a fine-tune does (`myodex_warp.training.finetune.load_prior`), on every task of `env.tasks`: the
way from experts distilled into one student (`train/distill.py`) to a multi-task PPO prior.
"""

from __future__ import annotations

from dataclasses import dataclass

from myodex_warp.errors import MyoDexError
from myodex_warp.training.config import TrainCfg
from myodex_warp.training.finetune import load_prior
from myodex_warp.training.runner import RunResult, train


@dataclass
class MultitaskCfg(TrainCfg):
  """A multi-task PPO run; every TrainCfg field, and the checkpoint it may start from."""

  prior: str = ""
  """A checkpoint the run starts from (a distilled student, `runs/student/student.pt`); empty: from scratch."""
  noise_std: float = 0.0
  """With `prior`, the action noise's standard deviation the run starts from; 0 keeps the prior's (as
  `train/finetune.py --noise-std`)."""


def train_multitask(cfg: MultitaskCfg) -> RunResult:
  """Trains (or resumes) the multi-task run, from `cfg.prior`'s weights where given."""
  if cfg.noise_std and not cfg.prior:
    raise MyoDexError(
      f"noise_std {cfg.noise_std} sets a prior's action noise, and no --prior is given; give --prior CHECKPOINT, "
      "or --ppo.init-noise-std for a run from scratch"
    )
  return train(cfg, prior=load_prior(cfg.prior, cfg.noise_std) if cfg.prior else None)
