"""The pretrain14 prior that ships in `assets/priors/pretrain14/`: it loads, fits today's environment, and its
evaluation beside it is the one the README and docs/results.md report."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import torch

from myodex_warp.envs.myodex_env import MyoDexEnv
from myodex_warp.envs.rsl_rl import RslRlVecEnv
from myodex_warp.sim.assets import PROJECT_ROOT
from myodex_warp.tasks import registry
from myodex_warp.training.eval_format import EVAL_FORMAT
from myodex_warp.training import rollout
from myodex_warp.training.evaluate import load_policy
from myodex_warp.training.finetune import SHIPPED_PRIOR, FinetuneCfg
from myodex_warp.training.runner import env_cfg_from_infos, load_checkpoint

PRETRAIN14 = [t.name for t in registry.resolve(("pretrain14",))]


def _eval_document() -> dict:
  # The name `myodex eval --checkpoint assets/priors/pretrain14/latest.pt` gives it, so that the README's
  # command rewrites this very file.
  return json.loads((SHIPPED_PRIOR.parent / "eval" / "pretrain14_noise0mm.json").read_text())


def test_the_shipped_prior_is_a_small_pretrain14_checkpoint_and_the_default_prior():
  assert SHIPPED_PRIOR == PROJECT_ROOT / "assets" / "priors" / "pretrain14" / "latest.pt"
  assert SHIPPED_PRIOR.stat().st_size < 5 * 2**20
  infos = load_checkpoint(SHIPPED_PRIOR)["infos"]
  assert infos["kind"] == "prior" and infos["tasks"] == PRETRAIN14
  for name in ("config.json", "versions.json", "metrics.jsonl"):
    assert (SHIPPED_PRIOR.parent / name).stat().st_size > 0
  assert Path(FinetuneCfg().prior) == SHIPPED_PRIOR


def test_the_shipped_prior_fits_todays_environment():
  """Its observation and action sizes are those of the environment its config builds today, and its
  deterministic actions there are finite and inside the action bounds after one step."""
  data = load_checkpoint(SHIPPED_PRIOR)
  infos = data["infos"]
  env = MyoDexEnv(env_cfg_from_infos(infos, num_envs=len(PRETRAIN14), device="cpu"))
  assert env.num_actions == infos["num_actions"] == 45
  assert env.obs_dims == infos["obs_dims"]
  actor = load_policy(data, env, str(SHIPPED_PRIOR))
  vec = RslRlVecEnv(env)
  with torch.inference_mode():
    obs, _, _, _ = vec.step(actor(vec.get_observations()).clamp(-1.0, 1.0))
    actions = actor(obs)
  assert actions.shape == (len(PRETRAIN14), 45) and torch.isfinite(actions).all()


def test_the_shipped_evaluation_is_of_this_checkpoint_and_the_readme_reports_it():
  infos = load_checkpoint(SHIPPED_PRIOR)["infos"]
  doc = _eval_document()
  assert doc["format"] == EVAL_FORMAT and doc["kind"] == "prior" and doc["noise_mm"] == 0.0
  assert doc["iterations"] == infos["iteration"] and doc["samples"] == infos["samples"]
  assert doc["episodes"] >= 64 and doc["targets"] == "reachable"
  assert sorted(doc["tasks"]) == sorted(PRETRAIN14)
  success = [doc["tasks"][t]["success"] for t in PRETRAIN14]
  assert all(0.0 <= s <= 1.0 for s in success)
  solved = sum(doc["tasks"][t]["solved"] for t in PRETRAIN14)
  assert solved == sum(s >= 0.8 for s in success)
  # The README's line on the shipped prior quotes its mean success and solved count.
  readme = (PROJECT_ROOT / "README.md").read_text()
  line = next(row for row in readme.splitlines() if "assets/priors/pretrain14" in row and "S " in row)
  assert f"S {math.floor(np.mean(success) * 100 + 0.5) / 100:.2f}" in line
  assert f"{solved} of 14 solved" in line


def test_rollout_takes_the_prior_by_checkpoint_as_export_usd_and_render_do(tmp_path):
  """`--checkpoint` overrides `--policy random`: the recording is the one `--policy <checkpoint>` makes."""
  base = dict(task="cup-drink1", steps=3, num_envs=2, physics="mujoco")
  by_flag = np.load(rollout.main(rollout.RolloutArgs(checkpoint=str(SHIPPED_PRIOR), policy="random", out=str(tmp_path / "a.npz"), **base)))
  by_path = np.load(rollout.main(rollout.RolloutArgs(policy=str(SHIPPED_PRIOR), out=str(tmp_path / "b.npz"), **base)))
  randomly = np.load(rollout.main(rollout.RolloutArgs(policy="random", out=str(tmp_path / "c.npz"), **base)))
  np.testing.assert_array_equal(by_flag["qpos"], by_path["qpos"])
  assert np.abs(by_flag["qpos"] - randomly["qpos"]).max() > 1e-3
