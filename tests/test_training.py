"""Training scripts and library on tiny runs (CPU, MuJoCo C backend): checkpoints, metrics, resume, fine-tuning,
distillation, evaluation and atomic checkpoint writes."""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
import warnings
from pathlib import Path

import pytest
import torch
from tensorboard.backend.event_processing.event_accumulator import EventAccumulator
from tensordict import TensorDict

from myodex_warp.analysis.report import load_eval
from myodex_warp.envs.config import EnvCfg
from myodex_warp.envs.myodex_env import NU, MyoDexEnv
from myodex_warp.errors import MyoDexError
from myodex_warp.mdp.terminations import TerminationCfg
from myodex_warp.sim.physics import MujocoPhysics, Overflow, PhysicsCfg
from myodex_warp.training import distill as distill_lib
from myodex_warp.training import finetune as finetune_lib
from myodex_warp.training import precision as precision_lib
from myodex_warp.training import runner as runner_lib
from myodex_warp.training.config import RunnerCfg, TrainCfg, check, cpu_preset, gpu_preset, paper_preset, parse_cli, samples_per_iteration
from myodex_warp.training.distill import DistillCfg, distill
from myodex_warp.training.evaluate import evaluate, evaluate_checkpoints, load_policy, mark_first_solved, run_episodes
from tiny_runs import ROOT, SAMPLES, TASKS, script, tiny_args

METRIC_KEYS = {"iteration", "samples", "wall_time", "samples_per_s", "processes", "collect_s", "update_s", "mean_reward", "step_reward", "episodes", "mean_success", "mean_error", "mean_length", "mean_lifted", "overflowed", "buffers", "tasks"}


@pytest.fixture(scope="module")
def expert(runs) -> runner_lib.RunResult:
  return script("single_task").main(tiny_args(runs, "expert", tasks=("cup-drink1",)))


def test_presets_map_table_a1():
  paper = paper_preset(TASKS)
  assert samples_per_iteration(paper) == 4096
  assert samples_per_iteration(paper) // paper.ppo.num_mini_batches == 256
  assert (paper.ppo.gamma, paper.ppo.lam, paper.ppo.clip_param, paper.ppo.learning_rate) == (0.95, 0.95, 0.2, 1e-5)
  assert paper.ppo.init_noise_std == pytest.approx(math.exp(-1.6), abs=2e-3)
  assert samples_per_iteration(gpu_preset(TASKS)) == 4096 * 24
  assert cpu_preset(TASKS).ppo is not cpu_preset(TASKS).ppo
  # The physics whose parity docs/performance.md records: one contact a pair but for two objects, whose worlds
  # get more constraint rows.
  physics = gpu_preset(TASKS).env.physics
  assert (physics.ccd_iterations, physics.multiccd, physics.multiccd_objects) == (16, False, ("wineglass", "scissors"))
  assert (physics.nconmax, physics.njmax, physics.multiccd_njmax) == (64, 480, 960)


def test_buffer_counts_become_one_tensorboard_scalar_each_and_per_group():
  counts = {
    "ncon_max": 30, "nefc_max": 700, "ncollision_max": 50,
    "groups": {
      "one_contact": {"ncon_max": 20, "nefc_max": 400, "ncollision_max": 35, "overflowed": False},
      "multiccd_objects": {"ncon_max": 10, "nefc_max": 700, "ncollision_max": 15, "overflowed": True},
    },
  }  # fmt: skip
  assert runner_lib._buffer_scalars(counts) == [
    ("Physics/ncon_max", 30), ("Physics/nefc_max", 700), ("Physics/ncollision_max", 50),
    ("Physics/one_contact/ncon_max", 20), ("Physics/one_contact/nefc_max", 400), ("Physics/one_contact/ncollision_max", 35),
    ("Physics/multiccd_objects/ncon_max", 10), ("Physics/multiccd_objects/nefc_max", 700),
    ("Physics/multiccd_objects/ncollision_max", 15),
  ]  # fmt: skip


def test_cli_overrides_and_errors():
  cfg = parse_cli(TASKS, "prior", ["--preset", "paper", "--env.num-envs", "4096", "--device", "cuda"])
  assert cfg.env.num_envs == 4096 and cfg.device == "cuda" and cfg.ppo.learning_rate == 1e-5
  argv = ["--preset", "gpu", "--env.physics.multiccd-njmax", "1200", "--env.physics.multiccd-objects", "wineglass"]
  cfg = parse_cli(TASKS, "prior", argv)
  assert cfg.env.physics.multiccd_njmax == 1200 and cfg.env.physics.multiccd_objects == ("wineglass",)
  with pytest.raises(MyoDexError, match="preset 'fast'.*cpu, gpu, paper"):
    parse_cli(TASKS, "prior", ["--preset", "fast"])
  too_many = cpu_preset(TASKS)
  too_many.ppo.num_mini_batches = 10**6
  with pytest.raises(MyoDexError, match="num_mini_batches is 1000000"):
    check(too_many)
  with pytest.raises(MyoDexError, match="run kind 'teacher'"):
    check(TrainCfg(kind="teacher"))


def test_update_precision(runs):
  from myodex_warp.training.config import rsl_rl_cfg

  cfg = cpu_preset(TASKS)
  assert cfg.ppo.update_precision == "fp32" and rsl_rl_cfg(cfg)["algorithm"]["use_mixed_precision"] is False
  cfg.ppo.update_precision = "bf16"
  assert rsl_rl_cfg(cfg)["algorithm"]["use_mixed_precision"] is True
  cfg.ppo.update_precision = "fp16"
  with pytest.raises(MyoDexError, match="update precision 'fp16'; accepted: bf16, fp32, tf32"):
    check(cfg)

  class Alg:
    use_mixed_precision = False

  alg, before = Alg(), torch.backends.cuda.matmul.allow_tf32
  with precision_lib.update_precision(alg, "tf32"):
    assert torch.backends.cuda.matmul.allow_tf32 and not alg.use_mixed_precision
  assert torch.backends.cuda.matmul.allow_tf32 == before
  with pytest.raises(RuntimeError), precision_lib.update_precision(alg, "bf16"):
    assert alg.use_mixed_precision and not torch.backends.cuda.matmul.allow_tf32
    raise RuntimeError("the settings are restored on errors too")
  assert not alg.use_mixed_precision and torch.backends.cuda.matmul.allow_tf32 == before

  # A bf16 run trains: its losses are finite and its return is logged.
  result = script("multitask").main(tiny_args(runs, "bf16", iterations=1) + ["--ppo.update-precision", "bf16"])
  record = runner_lib.read_jsonl(result.run_dir / "metrics.jsonl")[-1]
  assert math.isfinite(record["step_reward"]) and record["update_s"] > 0
  assert json.loads((result.run_dir / "config.json").read_text())["ppo"]["update_precision"] == "bf16"


def test_multitask_writes_run_and_resumes(prior, runs):
  run_dir = prior.run_dir
  for name in ("config.json", "versions.json", "latest.pt", "model_2.pt", "curve.png", "metrics.jsonl"):
    assert (run_dir / name).is_file(), name
  assert list(run_dir.glob("events.out.tfevents.*"))
  versions = json.loads((run_dir / "versions.json").read_text())
  assert {"python", "torch", "mujoco", "mujoco_warp", "warp", "rsl_rl", "git"} <= set(versions)
  # A CPU run names the processor it ran on, and the config the preset its flags change.
  assert versions["hardware"].endswith(f", {os.cpu_count()} cores")
  assert json.loads((run_dir / "config.json").read_text())["preset"] == "cpu"
  records = runner_lib.read_jsonl(run_dir / "metrics.jsonl")
  assert [r["iteration"] for r in records] == [1, 2]
  assert [r["samples"] for r in records] == [SAMPLES, 2 * SAMPLES]
  assert all(set(r) == METRIC_KEYS for r in records)
  # The two phases split the iteration's time, whose sum over iterations is the run's wall time.
  for r in records:
    assert r["collect_s"] > 0 and r["update_s"] > 0
    assert abs(SAMPLES / (r["collect_s"] + r["update_s"]) - r["samples_per_s"]) < 0.01 * r["samples_per_s"]
  assert abs(sum(r["collect_s"] + r["update_s"] for r in records) - records[-1]["wall_time"]) < 0.01
  assert [r["overflowed"] for r in records] == [False, False]
  # MuJoCo C's busiest world of each iteration: the hand rests against joint limits, so it has rows.
  assert all(set(r["buffers"]) == {"ncon_max", "nefc_max", "ncollision_max"} and r["buffers"]["nefc_max"] > 0 for r in records)
  assert set(records[-1]["tasks"]) <= set(TASKS)
  data = runner_lib.load_checkpoint(run_dir / "latest.pt")
  assert data["iter"] == 2 and (data["infos"]["iteration"], data["infos"]["samples"]) == (2, 2 * SAMPLES)
  assert data["infos"]["kind"] == "prior" and data["infos"]["tasks"] == list(TASKS)

  # A resumed run continues in the same directory up to the new budget, with its counters intact.
  resumed = script("multitask").main(tiny_args(runs, "prior", iterations=4) + ["--resume", str(run_dir)])
  assert resumed.run_dir == run_dir
  assert (resumed.progress.iteration, resumed.progress.samples) == (4, 4 * SAMPLES)
  records = runner_lib.read_jsonl(run_dir / "metrics.jsonl")
  assert [r["iteration"] for r in records] == [1, 2, 3, 4]
  assert [r["samples"] for r in records] == [SAMPLES * i for i in (1, 2, 3, 4)]
  data = runner_lib.load_checkpoint(run_dir / "latest.pt")
  assert (data["iter"], data["infos"]["samples"]) == (4, 4 * SAMPLES)
  assert (run_dir / "model_4.pt").is_file()
  # The resuming process's versions are kept beside those of the process that started the run.
  recorded = json.loads((run_dir / "versions.json").read_text())
  assert {k: recorded[k] for k in versions} == versions
  (resume,) = recorded["resumes"]
  assert resume["iteration"] == 2 and set(resume) == set(versions) | {"iteration"}


def test_a_weights_only_checkpoint_keeps_the_networks_and_refuses_a_resume(prior, tmp_path):
  """`write_weights`: the actor and critic with their normalisers to the bit, in about a third of the file
  (0.34 measured on a full-size checkpoint); a run resumed from it is refused, its records left."""
  run_dir = tmp_path / "run"
  run_dir.mkdir()
  for name in ("config.json", "versions.json", "metrics.jsonl"):
    (run_dir / name).write_bytes((prior.run_dir / name).read_bytes())
  full = prior.run_dir / "model_2.pt"
  slim = runner_lib.write_weights(full, run_dir / "latest.pt")
  data, weights = runner_lib.load_checkpoint(full), runner_lib.load_checkpoint(slim)
  assert set(weights) == {"actor_state_dict", "critic_state_dict", "iter", "infos"} and weights["infos"] == data["infos"]
  for part in ("actor_state_dict", "critic_state_dict"):
    assert set(weights[part]) == set(data[part])
    for key, tensor in data[part].items():
      assert torch.equal(weights[part][key], tensor), f"{part}.{key}"
  assert slim.stat().st_size < 0.4 * full.stat().st_size
  records = (run_dir / "metrics.jsonl").read_text()
  with pytest.raises(MyoDexError, match=r"latest.pt holds weights only, no optimizer state, so no run resumes from it"):
    script("multitask").main(tiny_args(tmp_path, "prior", iterations=4) + ["--resume", str(run_dir)])
  assert (run_dir / "metrics.jsonl").read_text() == records


def test_existing_run_needs_resume(prior, runs):
  with pytest.raises(MyoDexError, match="already holds a run"):
    script("multitask").main(tiny_args(runs, "prior"))


def test_single_task_expert(expert):
  data = runner_lib.load_checkpoint(expert.checkpoint)
  assert data["infos"]["kind"] == "expert" and data["infos"]["tasks"] == ["cup-drink1"]
  assert len(runner_lib.read_jsonl(expert.run_dir / "metrics.jsonl")) == 2


@pytest.mark.parametrize("noise_std", [0.0, 0.05])
def test_finetune_starts_from_prior(prior, runs, monkeypatch, noise_std):
  prior_ckpt = prior.run_dir / "model_2.pt"
  expected = runner_lib.load_checkpoint(prior_ckpt)
  if noise_std:
    # --noise-std replaces the prior's learned log-std in every action, and nothing else.
    log_std = expected["actor_state_dict"]["distribution.log_std_param"]
    assert not torch.allclose(log_std, torch.full_like(log_std, math.log(noise_std)))
    log_std.fill_(math.log(noise_std))
  loaded = {}
  load_prior = finetune_lib.load_prior

  def recording_load_prior(path, std):
    apply = load_prior(path, std)

    def record(runner, env):
      apply(runner, env)
      loaded["actor"] = {k: v.clone() for k, v in runner.alg.actor.state_dict().items()}
      loaded["critic"] = {k: v.clone() for k, v in runner.alg.critic.state_dict().items()}

    return record

  monkeypatch.setattr(finetune_lib, "load_prior", recording_load_prior)
  args = tiny_args(runs, f"finetune_std{noise_std}", tasks=("airplane-lift",))
  args += ["--prior", str(prior_ckpt), "--budgets", "64", "100000"]
  args += ["--noise-std", str(noise_std)]
  result, summary = script("finetune").main(args)
  for part in ("actor", "critic"):
    state = expected[f"{part}_state_dict"]
    assert set(loaded[part]) == set(state)
    assert any("obs_normalizer" in k for k in state)
    for key, tensor in state.items():
      assert torch.equal(loaded[part][key], tensor), f"{part}.{key}"
  saved = json.loads((result.run_dir / "finetune.json").read_text())
  assert saved == summary and saved["task"] == "airplane-lift" and saved["prior"] == str(prior_ckpt)
  assert set(saved["success_at"]) == {"64", "100000"} and saved["success_at"]["100000"] is None
  assert saved["final"]["iteration"] == 2 and saved["final"]["samples"] == 2 * SAMPLES
  assert runner_lib.load_checkpoint(result.checkpoint)["infos"]["kind"] == "finetune"


@pytest.fixture(scope="module")
def student(expert, tmp_path_factory) -> Path:
  """A student distilled from the cup-drink1 expert on 256 pairs."""
  out = tmp_path_factory.mktemp("student")
  args = ["--experts", str(expert.checkpoint), "--pairs-per-expert", "256", "--num-envs", "8", "--epochs", "1", "--batch-size", "64"]
  return script("distill").main(args + ["--out", str(out)])[0]


def record_prior_load(monkeypatch) -> dict:
  """Makes the fine-tunes record the critic before the prior is loaded (`fresh critic`, as the run's seed
  initialised it) and the actor and critic after."""
  loaded = {}
  load_prior = finetune_lib.load_prior

  def recording_load_prior(path, std):
    apply = load_prior(path, std)

    def record(runner, env):
      loaded["fresh critic"] = {k: v.clone() for k, v in runner.alg.critic.state_dict().items()}
      apply(runner, env)
      loaded["actor"] = {k: v.clone() for k, v in runner.alg.actor.state_dict().items()}
      loaded["critic"] = {k: v.clone() for k, v in runner.alg.critic.state_dict().items()}

    return record

  monkeypatch.setattr(finetune_lib, "load_prior", recording_load_prior)
  return loaded


def test_finetune_from_a_student_takes_its_actor_and_a_fresh_critic(student, runs, monkeypatch):
  """A distilled student has no critic: the fine-tune loads its actor and leaves the critic as the run's seed
  initialised it."""
  loaded = record_prior_load(monkeypatch)
  args = tiny_args(runs, "finetune_student", tasks=("cup-drink1",), iterations=1) + ["--prior", str(student)]
  result, summary = script("finetune").main(args)
  expected = runner_lib.load_checkpoint(student)["actor_state_dict"]
  assert set(loaded["actor"]) == set(expected)
  for key, tensor in expected.items():
    assert torch.equal(loaded["actor"][key], tensor), f"actor.{key}"
  for key, tensor in loaded["fresh critic"].items():
    assert torch.equal(loaded["critic"][key], tensor), f"critic.{key}"
  # The student's actor is no fresh one: its normaliser has counted the distilled pairs.
  assert int(expected["obs_normalizer.count"]) == 256
  assert summary["prior"] == str(student) and summary["final"]["iteration"] == 1


def test_critic_warmup_keeps_the_students_actor_for_its_iterations(student, runs):
  """With --ppo.critic-warmup 1 the first update trains the critic alone: model_1's actor has the student's weights
  and noise (its normaliser has counted the rollout), and the second update moves them."""
  args = tiny_args(runs, "finetune_warmup", tasks=("cup-drink1",), iterations=2, save_interval=1)
  result, _ = script("finetune").main(args + ["--prior", str(student), "--ppo.critic-warmup", "1"])
  start = runner_lib.load_checkpoint(student)["actor_state_dict"]
  first, second = (runner_lib.load_checkpoint(result.run_dir / f"model_{i}.pt") for i in (1, 2))
  weights = [k for k in start if not k.startswith("obs_normalizer")]
  assert "distribution.log_std_param" in weights
  for key in weights:
    assert torch.equal(first["actor_state_dict"][key], start[key]), key
  assert not torch.equal(second["actor_state_dict"]["mlp.0.weight"], start["mlp.0.weight"])
  assert int(first["actor_state_dict"]["obs_normalizer.count"]) == 256 + SAMPLES
  # Adam stepped the critic's parameters alone, which follow the actor's in the optimizer's list.
  critic = [k for k in first["critic_state_dict"] if not k.startswith("obs_normalizer")]
  assert set(first["optimizer_state_dict"]["state"]) == set(range(len(weights), len(weights) + len(critic)))
  assert set(second["optimizer_state_dict"]["state"]) == set(range(len(weights) + len(critic)))


def test_the_warmup_trains_the_critic_at_its_own_rate_and_the_actor_starts_at_the_runs(student, runs, monkeypatch):
  """With one Adam step an iteration, a parameter's first step is its rate times g / (|g| + eps), so the largest
  is the rate: the warm-up's moves the critic by 1e-3, the actor's first step after it by 1e-5, the run's rate,
  which the checkpoints' optimizer holds."""
  loaded = record_prior_load(monkeypatch)
  args = tiny_args(runs, "finetune_warmup_rate", tasks=("cup-drink1",), iterations=2, save_interval=1)
  one_step = ["--ppo.num-learning-epochs", "1", "--ppo.num-mini-batches", "1", "--ppo.schedule", "fixed"]
  rates = ["--ppo.learning-rate", "1e-5", "--ppo.critic-warmup", "1", "--ppo.critic-warmup-learning-rate", "1e-3"]
  result, _ = script("finetune").main(args + one_step + rates + ["--prior", str(student)])
  first, second = (runner_lib.load_checkpoint(result.run_dir / f"model_{i}.pt") for i in (1, 2))

  def largest_step(before: dict, after: dict) -> float:
    return max(float((after[k] - before[k]).abs().max()) for k in before if not k.startswith("obs_normalizer"))

  # Within float32's spacing at the parameters' size (1.2e-7 near 1.6, the log-std), 1.2 % of the smaller step.
  assert largest_step(loaded["critic"], first["critic_state_dict"]) == pytest.approx(1e-3, rel=0.02)
  assert largest_step(loaded["actor"], first["actor_state_dict"]) == 0.0
  assert largest_step(first["actor_state_dict"], second["actor_state_dict"]) == pytest.approx(1e-5, rel=0.02)
  for data in (first, second):
    assert data["optimizer_state_dict"]["param_groups"][0]["lr"] == 1e-5
  # TensorBoard logs the rate each update stepped at.
  events = EventAccumulator(str(result.run_dir))
  events.Reload()
  assert [e.value for e in events.Scalars("Loss/learning_rate")] == pytest.approx([1e-3, 1e-5], rel=1e-6)


def test_a_critic_warmup_rate_needs_a_warmup(student, runs):
  args = tiny_args(runs, "finetune_rate_alone", tasks=("cup-drink1",)) + ["--prior", str(student)]
  with pytest.raises(MyoDexError, match=r"ppo.critic_warmup_learning_rate 0.001 is the rate of a warm-up, and ppo.critic_warmup is 0"):
    script("finetune").main(args + ["--ppo.critic-warmup-learning-rate", "1e-3"])
  with pytest.raises(MyoDexError, match=r"ppo.critic_warmup_learning_rate is -0.001; give a learning rate > 0"):
    script("finetune").main(args + ["--ppo.critic-warmup", "1", "--ppo.critic-warmup-learning-rate", "-1e-3"])
  assert not (runs / "finetune_rate_alone").exists()


def test_a_multitask_run_starts_from_a_student(student, runs):
  """`train/multitask.py --prior` loads the student into a run over two tasks: with its one iteration a critic
  warm-up, model_1's actor has the student's weights and the noise it was given, and the run is a prior."""
  args = tiny_args(runs, "multitask_student", tasks=("cup-drink1", "airplane-lift"), iterations=1, save_interval=1)
  result = script("multitask").main(args + ["--prior", str(student), "--noise-std", "0.05", "--ppo.critic-warmup", "1"])
  start = runner_lib.load_checkpoint(student)["actor_state_dict"]
  data = runner_lib.load_checkpoint(result.run_dir / "model_1.pt")
  assert data["infos"]["kind"] == "prior" and data["infos"]["tasks"] == ["cup-drink1", "airplane-lift"]
  for key, tensor in start.items():
    if key == "distribution.log_std_param":
      torch.testing.assert_close(data["actor_state_dict"][key], torch.full_like(tensor, math.log(0.05)))
    elif not key.startswith("obs_normalizer"):
      assert torch.equal(data["actor_state_dict"][key], tensor), key
  assert json.loads((result.run_dir / "config.json").read_text())["prior"] == str(student)


def test_a_multitask_noise_std_needs_a_prior(runs):
  with pytest.raises(MyoDexError, match=r"noise_std 0.05 sets a prior's action noise, and no --prior is given"):
    script("multitask").main(tiny_args(runs, "multitask_noise_alone") + ["--noise-std", "0.05"])
  assert not (runs / "multitask_noise_alone").exists()


def test_a_frozen_actor_normalizer_stays_the_students(student, runs):
  """--ppo.freeze-actor-normalizer keeps the actor's normaliser as the student's, also when the run resumes; the
  critic's counts every sample."""
  args = tiny_args(runs, "finetune_frozen", tasks=("cup-drink1",), iterations=1) + ["--prior", str(student), "--ppo.freeze-actor-normalizer"]
  result, _ = script("finetune").main(args)
  resumed = runner_lib.train(TrainCfg(resume=str(result.run_dir), runner=RunnerCfg(max_iterations=2)))
  start = runner_lib.load_checkpoint(student)["actor_state_dict"]
  for path in (result.run_dir / "model_1.pt", resumed.checkpoint):
    data = runner_lib.load_checkpoint(path)
    for key in ("obs_normalizer._mean", "obs_normalizer._std", "obs_normalizer.count"):
      assert torch.equal(data["actor_state_dict"][key], start[key]), f"{path.name}: {key}"
  assert int(data["critic_state_dict"]["obs_normalizer.count"]) == 2 * SAMPLES


def test_finetune_refuses_a_negative_critic_warmup(student, runs):
  args = tiny_args(runs, "finetune_bad_warmup", tasks=("cup-drink1",)) + ["--prior", str(student), "--ppo.critic-warmup", "-1"]
  with pytest.raises(MyoDexError, match=r"ppo.critic_warmup is -1; give a number of iterations >= 0"):
    script("finetune").main(args)
  assert not (runs / "finetune_bad_warmup").exists()


def test_a_checkpoint_is_due_at_the_interval_the_end_and_each_budget():
  """100 samples an iteration, a checkpoint every 5 of 12 iterations and at budgets 250 and 400: iterations 3
  (250 first reached after 300), 4 (400 reached exactly), 5, 10 and 12."""
  due = [it for it in range(1, 13) if runner_lib.checkpoint_due(it, 100 * it, 100, 5, 12, (250, 400))]
  assert due == [3, 4, 5, 10, 12]


def test_a_finetune_writes_a_checkpoint_at_each_budget(prior, runs):
  """Three iterations of SAMPLES, a checkpoint every 10 and a budget just past the first iteration's samples:
  model_2.pt (the budget) and model_3.pt (the end), no model_1.pt."""
  args = tiny_args(runs, "finetune_budgets", tasks=("airplane-lift",), iterations=3, save_interval=10)
  result, _ = script("finetune").main(args + ["--prior", str(prior.checkpoint), "--budgets", str(SAMPLES + 1)])
  assert sorted(path.name for path in result.run_dir.glob("model_*.pt")) == ["model_2.pt", "model_3.pt"]


def test_solve_summary_finds_first_solved_iteration():
  records = [{"iteration": i, "samples": 10 * i, "mean_success": s} for i, s in enumerate([None, 0.5, 0.85, 0.7, 0.9], 1)]
  summary = finetune_lib.solve_summary(records, (25, 1000), 0.8)
  assert summary["solved_at"] == {"iteration": 3, "samples": 30}
  assert summary["success_at"] == {"25": 0.85, "1000": None}


def test_finetune_rejects_mismatched_checkpoint(prior, runs, tmp_path):
  data = runner_lib.load_checkpoint(prior.checkpoint)
  data["infos"]["obs_dims"] = {"policy": 100, "critic": 100}
  bad = runner_lib.atomic_save(data, tmp_path / "bad.pt")
  args = tiny_args(runs, "mismatch", tasks=("airplane-lift",)) + ["--prior", str(bad)]
  with pytest.raises(MyoDexError, match=r"size 100 but the environment's has \d+"):
    script("finetune").main(args)


@pytest.mark.parametrize("bad", [-0.1, float("nan")])
def test_finetune_rejects_bad_noise_std(prior, bad):
  with pytest.raises(MyoDexError, match=rf"noise_std {bad} is not a standard deviation"):
    finetune_lib.load_prior(prior.checkpoint, bad)


def test_distillation_lowers_imitation_loss(expert, tmp_path):
  out = tmp_path / "student"
  args = ["--experts", str(expert.checkpoint), "--pairs-per-expert", "512", "--num-envs", "8", "--epochs", "4", "--batch-size", "64"]
  path, losses = script("distill").main(args + ["--hidden-dims", "64", "32", "--out", str(out)])
  assert len(losses) == 5 and losses[-1] < losses[0]
  data = runner_lib.load_checkpoint(path)
  assert data["infos"]["kind"] == "student" and "critic_state_dict" not in data
  assert json.loads((out / "distill.json").read_text())["losses"] == losses
  docs = evaluate(path, episodes=1, out_dir=tmp_path / "eval")
  assert load_eval(tmp_path / "eval" / "student_noise0mm.json")["kind"] == "student"
  assert docs[0.0]["samples"] == 512


def test_noisy_rollouts_label_their_states_with_the_experts_mean_actions(expert):
  """--noise-std steps the expert's rollout with noise; the pairs are the states it reaches and the expert's mean
  action in each of them. Its first states are the reset's, its later ones those the noiseless rollout misses."""
  torch.manual_seed(0)
  clean_obs, _, _ = distill_lib.collect(expert.checkpoint, 64, 8, "cpu")
  noisy_obs, labels, _ = distill_lib.collect(expert.checkpoint, 64, 8, "cpu", noise_std=0.1)
  assert torch.equal(noisy_obs[:8], clean_obs[:8])
  assert (noisy_obs[8:] - clean_obs[8:]).abs().max() > 1e-3
  data = runner_lib.load_checkpoint(expert.checkpoint)
  env = MyoDexEnv(runner_lib.env_cfg_from_infos(data["infos"], num_envs=8, device="cpu"))
  actor = load_policy(data, env, str(expert.checkpoint))
  with torch.inference_mode():
    mean = actor(TensorDict({"policy": noisy_obs}, batch_size=[len(noisy_obs)]))
  torch.testing.assert_close(labels, mean, rtol=0, atol=1e-6)


def test_dagger_rolls_the_student_out_and_labels_its_states_with_the_experts_actions(expert, student, tmp_path):
  """A DAgger pair is a state the student's own rollout reaches and the expert's mean action there: with the
  expert driving, the rollout is the expert's; with the student, it parts from it after the reset's states."""
  data = runner_lib.load_checkpoint(expert.checkpoint)
  env = MyoDexEnv(runner_lib.env_cfg_from_infos(data["infos"], num_envs=8, device="cpu"))
  expert_actor = load_policy(data, env, str(expert.checkpoint))
  student_actor = load_policy(runner_lib.load_checkpoint(student), env, str(student))
  own_obs, own_labels, _ = distill_lib.collect(expert.checkpoint, 64, 8, "cpu")
  driven_obs, driven_labels, _ = distill_lib.collect(expert.checkpoint, 64, 8, "cpu", driver=expert_actor)
  assert torch.equal(driven_obs, own_obs) and torch.equal(driven_labels, own_labels)
  dagger_obs, dagger_labels, _ = distill_lib.collect(expert.checkpoint, 64, 8, "cpu", driver=student_actor)
  assert torch.equal(dagger_obs[:8], own_obs[:8])
  assert (dagger_obs[8:] - own_obs[8:]).abs().max() > 1e-3
  with torch.inference_mode():
    mean = expert_actor(TensorDict({"policy": dagger_obs}, batch_size=[len(dagger_obs)]))
  torch.testing.assert_close(dagger_labels, mean, rtol=0, atol=1e-6)
  # Two rounds add 128 pairs each to the cloning's 128 and train 2 more epochs each on the grown set.
  args = ["--experts", str(expert.checkpoint), "--pairs-per-expert", "128", "--num-envs", "8", "--epochs", "2", "--batch-size", "64"]
  path, losses = script("distill").main(args + ["--dagger-rounds", "2", "--out", str(tmp_path / "dagger")])
  record = json.loads((tmp_path / "dagger" / "distill.json").read_text())
  assert len(losses) == 1 + 3 * 2 and record["losses"] == losses
  assert [r["pairs"] for r in record["dagger"]] == [256, 384]
  assert all(r["loss_on_its_states"] > 0 for r in record["dagger"])
  assert runner_lib.load_checkpoint(path)["infos"]["samples"] == 384


def test_distill_refuses_negative_dagger_rounds(expert, tmp_path):
  with pytest.raises(MyoDexError, match=r"dagger_rounds is -1; give a number of rounds >= 0"):
    script("distill").main(["--experts", str(expert.checkpoint), "--dagger-rounds", "-1", "--out", str(tmp_path / "s")])
  assert not (tmp_path / "s").exists()


def test_distill_refuses_a_bad_noise_std(expert, tmp_path):
  with pytest.raises(MyoDexError, match=r"noise_std -0.1 is not a standard deviation; give one >= 0"):
    script("distill").main(["--experts", str(expert.checkpoint), "--noise-std", "-0.1", "--out", str(tmp_path / "s")])
  assert not (tmp_path / "s").exists()


def test_distill_needs_experts(tmp_path):
  with pytest.raises(MyoDexError, match="at least one expert"):
    distill(DistillCfg(out=str(tmp_path)))


def test_evaluate_reports_overflowing_buffers_once_per_level(prior, tmp_path, monkeypatch):
  # MuJoCo C's arena cannot be made to fill here, so its report is replaced by a full one.
  calls = []

  def overflow(physics):
    calls.append(physics)
    warnings.warn("MuJoCo C's arena filled", UserWarning, stacklevel=2)
    return Overflow(overflowed=True, messages=["MuJoCo C's arena filled"])

  monkeypatch.setattr(MujocoPhysics, "overflow", overflow)
  with pytest.warns(UserWarning, match="arena filled"):
    evaluate(prior.checkpoint, episodes=1, noise_mm=(0.0, 20.0), out_dir=tmp_path)
  assert len(calls) == 2


def test_evaluate_writes_eval_documents(prior, tmp_path):
  docs = evaluate(prior.checkpoint, episodes=2, noise_mm=(0.0, 20.0), label="MyoDex-2", out_dir=tmp_path)
  assert set(docs) == {0.0, 20.0}
  for level in (0, 20):
    doc = load_eval(tmp_path / f"MyoDex-2_noise{level}mm.json")
    assert doc["kind"] == "prior" and doc["noise_mm"] == level and set(doc["tasks"]) == set(TASKS)
    # What the numbers were measured against: the targets and the action mapping of the run.
    assert doc["targets"] == "reachable" and doc["actions"] == {"arm": "absolute", "arm_scale": 0.5}
    assert doc["mean"]["num_tasks"] == 2 and all(t["episodes"] == 2 for t in doc["tasks"].values())
    assert doc["iterations"] == runner_lib.load_checkpoint(prior.checkpoint)["infos"]["iteration"]


def test_the_samples_to_solve_are_the_earliest_solving_checkpoints():
  """Three checkpoints given out of order: cup solved from the second on, apple never, plane at the first and
  not at the third, which still records the first."""

  def doc(samples: int, solved: dict[str, bool]) -> dict:
    return {"samples": samples, "iterations": samples // 100, "tasks": {task: {"solved": s} for task, s in solved.items()}}

  late = doc(300, {"cup": True, "apple": False, "plane": False})
  first = doc(100, {"cup": False, "apple": False, "plane": True})
  middle = doc(200, {"cup": True, "apple": False, "plane": True})
  mark_first_solved([late, first, middle])
  to_solve = lambda d: {t: (e["samples_to_solve"], e["iterations_to_solve"]) for t, e in d["tasks"].items()}  # noqa: E731
  assert to_solve(first) == {"cup": (None, None), "apple": (None, None), "plane": (100, 1)}
  assert to_solve(middle) == {"cup": (200, 2), "apple": (None, None), "plane": (100, 1)}
  assert to_solve(late) == {"cup": (200, 2), "apple": (None, None), "plane": (100, 1)}


def test_a_runs_checkpoints_scored_together_record_the_samples_to_solve(prior, tmp_path):
  """Two checkpoints of one run: each document has every task's samples to solve (none solves: null), and
  load_eval accepts them; a checkpoint scored alone has none."""
  data = runner_lib.load_checkpoint(prior.checkpoint)
  (tmp_path / "run").mkdir()
  runner_lib.atomic_save(data, tmp_path / "run" / "model_2.pt")
  data["infos"].update(iteration=1, samples=SAMPLES)
  runner_lib.atomic_save(data, tmp_path / "run" / "model_1.pt")
  results = evaluate_checkpoints([tmp_path / "run" / "model_1.pt", tmp_path / "run" / "model_2.pt"], episodes=1, out_dir=tmp_path / "both")
  for result in results:
    (path,) = result.directory.glob("*.json")
    for entry in load_eval(path)["tasks"].values():
      assert entry["samples_to_solve"] is None and entry["iterations_to_solve"] is None
  alone = evaluate(tmp_path / "run" / "model_1.pt", episodes=1, out_dir=tmp_path / "alone")[0.0]
  assert all("samples_to_solve" not in entry for entry in alone["tasks"].values())


def test_evaluation_counts_one_episode_a_world_however_early_it_ends():
  """Every episode ends at its first step (object_fail 0): 3 worlds a task give 3 episodes, not 3 × 75."""
  cfg = EnvCfg(tasks=TASKS, num_envs=6, physics=PhysicsCfg(backend="mujoco", nthread=2), terminations=TerminationCfg(object_fail=0.0))
  env = MyoDexEnv(cfg)
  metrics = run_episodes(env, lambda obs, stochastic_output: torch.zeros(env.num_envs, NU))
  assert {task: row["episodes"] for task, row in metrics.items()} == {task: 3 for task in TASKS}
  # The env counts as it did before, and training's metrics count every episode that ends: 6 worlds × 75 steps
  # of one-step episodes.
  assert env.first_episodes_only is False
  env.reset()
  for _ in range(75):
    env.step(torch.zeros(env.num_envs, NU))
  assert sum(row["episodes"] for row in env.pop_metrics().values()) == 6 * 75


def test_interrupted_checkpoint_write_keeps_last_good(tmp_path, monkeypatch):
  path = runner_lib.atomic_save({"iter": 1}, tmp_path / "latest.pt")
  real_save = torch.save

  def dying_save(obj, f):
    f.write(b"partial checkpoint")
    raise KeyboardInterrupt("killed mid-write")

  monkeypatch.setattr(torch, "save", dying_save)
  with pytest.raises(KeyboardInterrupt):
    runner_lib.atomic_save({"iter": 2}, path)
  monkeypatch.setattr(torch, "save", real_save)
  assert torch.load(path)["iter"] == 1
  assert [p.name for p in tmp_path.iterdir()] == ["latest.pt"]


def test_checkpoint_write_gets_the_mode_of_a_plain_open(tmp_path):
  # Under umask 027 a new file opened for writing is rw-r----- (0o640); mkstemp alone would leave rw------- (0o600).
  old = os.umask(0o027)
  try:
    path = runner_lib.atomic_save({"iter": 1}, tmp_path / "latest.pt")
  finally:
    os.umask(old)
  assert path.stat().st_mode & 0o777 == 0o640
  # A file that exists keeps its own mode across the rename.
  path.chmod(0o664)
  runner_lib.atomic_save({"iter": 2}, path)
  assert path.stat().st_mode & 0o777 == 0o664
  assert torch.load(path)["iter"] == 2


def test_multitask_script_subprocess(tmp_path):
  args = tiny_args(tmp_path, "smoke", tasks=("cup-drink1",), iterations=1)
  out = subprocess.run([sys.executable, "train/multitask.py", *args], cwd=ROOT, capture_output=True, text=True, timeout=300)
  assert out.returncode == 0, out.stderr[-2000:]
  assert "it 1/1" in out.stdout
  assert (tmp_path / "smoke" / "latest.pt").is_file()
  bad = subprocess.run([sys.executable, "train/multitask.py", "--preset", "fast"], cwd=ROOT, capture_output=True, text=True, timeout=300)
  assert bad.returncode == 1 and bad.stderr.strip().startswith("error: unknown preset 'fast'")


def test_metrics_record_gives_the_episode_length_beside_the_error():
  """Two tasks' episode means, as the env reports them: the record's means over tasks and the progress line."""
  rows = {"a": {"success": 0.5, "error": 0.02, "length": 75.0, "lifted": 1.0}, "b": {"success": 0.1, "error": 0.06, "length": 15.0, "lifted": 0.25}}
  record = runner_lib._metrics_record(runner_lib.Progress(3, 300, 12.0), 2.0, 100, (1.5, 4), 0.02, rows, 1)
  assert record["mean_success"] == pytest.approx(0.3) and record["mean_error"] == pytest.approx(0.04)
  assert record["mean_length"] == 45.0 and record["mean_lifted"] == 0.625 and record["tasks"]["b"] == rows["b"]
  record["overflowed"] = False
  line = runner_lib._progress_line(record, 10)
  assert line.startswith("it 3/10  samples 300  success 0.300  error 0.040 m over 45.0 steps  lifted 0.62  return 1.50  50 samples/s")
