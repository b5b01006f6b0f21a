"""Many learners in one process (myodex_warp/training/learners.py, batched_ppo.py): one learner's PPO update against
rsl-rl's PPO on the same data, the stacked Adam against torch's, and on tiny CPU runs (MuJoCo C backend) a learner
in a group of three against the same learner trained alone, its run directory, evaluation and resume."""

from __future__ import annotations

import copy
import dataclasses
import json
import math
import os

import pytest
import torch
from rsl_rl.algorithms import PPO
from rsl_rl.storage import RolloutStorage
from tensordict import TensorDict
from test_training import METRIC_KEYS

from myodex_warp.envs.config import EnvCfg
from myodex_warp.errors import MyoDexError
from myodex_warp.sim.physics import PhysicsCfg
from myodex_warp.training import batched_ppo as bp
from myodex_warp.training import learners as learners_lib
from myodex_warp.training import runner as runner_lib
from myodex_warp.training.config import PpoCfg, RunnerCfg, TrainCfg, rsl_rl_cfg
from myodex_warp.training.evaluate import evaluate

# Each learner's worlds a multiple of 16 (one AVX-512 vector of floats): the environment's float32 terms then
# put a learner's elements on the same SIMD lanes in the group as alone, which makes the match exact
# (docs/learners.md).
WORLDS = 16
STEPS = 4
ITERATIONS = 2
SMALL_PPO = dict(learning_rate=1e-3, schedule="adaptive", num_mini_batches=4, num_learning_epochs=2, actor_hidden_dims=(32, 16), critic_hidden_dims=(32, 16))


# One update against rsl-rl ------------------------------------------------------------------------------------


def _rollout(g: torch.Generator, n: int, steps: int, dims=(10, 13)) -> tuple[list[TensorDict], torch.Tensor, torch.Tensor, torch.Tensor]:
  obs = [
    TensorDict({"policy": torch.randn(n, dims[0], generator=g) * 3 + 1, "critic": torch.randn(n, dims[1], generator=g)}, batch_size=[n])
    for _ in range(steps + 1)
  ]
  rewards = torch.randn(steps, n, generator=g)
  dones = torch.rand(steps, n, generator=g) < 0.2
  time_outs = dones & (torch.rand(steps, n, generator=g) < 0.5)
  return obs, rewards, dones, time_outs


def _paired(cfg: TrainCfg, n: int, steps: int, obs: list[TensorDict]) -> tuple[PPO, bp.BatchedPPO, torch.nn.Module]:
  """rsl-rl's PPO and a BatchedPPO of two learners, the second rsl-rl's networks (returned: the actor as built)."""
  train_cfg = rsl_rl_cfg(cfg)
  torch.manual_seed(0)
  actor, critic = bp.template_models(obs[0], train_cfg["actor"], train_cfg["critic"], train_cfg["obs_groups"])
  # Normalisers away from their initial state, so that their use and update are checked too.
  actor.update_normalization(obs[0])
  critic.update_normalization(obs[1])
  alg_kwargs = {k: v for k, v in train_cfg["algorithm"].items() if k != "class_name"}
  ref = PPO(copy.deepcopy(actor), copy.deepcopy(critic), RolloutStorage("rl", n, steps, obs[0], [45], "cpu"), device="cpu", **alg_kwargs)
  ref.train_mode()
  generators = [torch.Generator().manual_seed(1), torch.Generator().manual_seed(2)]
  mine = bp.BatchedPPO(bp.StackedModel(actor, 2, "cpu"), bp.StackedModel(critic, 2, "cpu"), cfg.ppo, generators, n, steps, obs[0])
  return ref, mine, actor


def _collect(ref: PPO, mine: bp.BatchedPPO, rollout, other) -> None:
  """One rollout: rsl-rl's on `rollout`, the batched learners' with learner 0 on `other` and learner 1 on
  `rollout`, with rsl-rl's sampled actions, so that both update on the same batch."""
  obs, rewards, dones, time_outs = rollout
  storage, steps = ref.storage, len(rewards)
  both = lambda a, b: torch.cat((a, b))  # noqa: E731
  for t in range(steps):
    ref.act(obs[t])
    ref.process_env_step(obs[t + 1], rewards[t], dones[t], {"time_outs": time_outs[t]})
    mine.act({key: both(other[0][t][key], obs[t][key]) for key in ("policy", "critic")})
    mine.storage.actions[t, 1] = storage.actions[t]
    mine.storage.actions_log_prob[t, 1] = storage.actions_log_prob[t, :, 0]
    mine.process_env_step(both(other[1][t], rewards[t]), both(other[2][t], dones[t]), both(other[3][t], time_outs[t]))
  ref.compute_returns(obs[steps])
  mine.compute_returns({key: both(other[0][steps][key], obs[steps][key]) for key in ("policy", "critic")})


def _update_both(ref: PPO, mine: bp.BatchedPPO, seed: int) -> tuple[dict, dict]:
  # rsl-rl draws its permutation from torch's global generator; learner 1's generator is seeded alike.
  torch.manual_seed(seed)
  mine.generators[1].manual_seed(seed)
  return ref.update(), mine.update()


def _assert_networks_match(ref: PPO, mine: bp.BatchedPPO, atol: float) -> None:
  for model, stacked in ((ref.actor, mine.actor), (ref.critic, mine.critic)):
    for name, value in model.state_dict().items():
      torch.testing.assert_close(stacked.state_dict(1)[name], value, rtol=0, atol=atol, msg=name)


@pytest.mark.parametrize("schedule, learning_rate, atol", [("adaptive", 1e-3, 1e-6), ("fixed", 3e-2, 2e-5)])
def test_one_learners_update_is_rsl_rl_ppos(schedule, learning_rate, atol):
  """Learner 1 of two gets rsl-rl's rollout (learner 0 other data); after GAE and one update of 2 epochs × 4
  mini-batches, its losses, rate and weights are rsl-rl's within float32 rounding. The adaptive rate changes
  on the way; the high fixed one moves the values beyond the clip, so value clipping decides the loss.

  Measured: weights within 5e-8 at the adaptive rate, 6e-6 at 3e-2, where Adam's division by the root of
  the second moment scales the rounding of near-zero gradients by up to the rate.
  """
  torch.set_num_threads(1)
  cfg = TrainCfg(ppo=PpoCfg(**{**SMALL_PPO, "schedule": schedule, "learning_rate": learning_rate}))
  steps, n = 8, 6
  g = torch.Generator().manual_seed(3)
  other, rollout = _rollout(g, n, steps), _rollout(g, n, steps)
  ref, mine, actor = _paired(cfg, n, steps, rollout[0])
  _collect(ref, mine, rollout, other)
  storage = ref.storage
  torch.testing.assert_close(mine.storage.values[:, 1], storage.values[..., 0], rtol=0, atol=1e-6)
  torch.testing.assert_close(mine.storage.returns[:, 1], storage.returns[..., 0], rtol=0, atol=1e-6)
  torch.testing.assert_close(mine.storage.advantages[:, 1], storage.advantages[..., 0], rtol=0, atol=1e-6)

  ref_losses, losses = _update_both(ref, mine, 11)
  for key in ("value", "surrogate", "entropy"):
    assert float(losses[key][1]) == pytest.approx(ref_losses[key], rel=1e-5, abs=1e-7)
  assert float(mine.learning_rate[1]) == ref.learning_rate
  assert (ref.learning_rate != learning_rate) == (schedule == "adaptive")
  _assert_networks_match(ref, mine, atol)
  # The update moved the weights by far more than the tolerance.
  assert (mine.actor.state_dict(1)["mlp.0.weight"] - actor.state_dict()["mlp.0.weight"]).abs().max() > 1e-4


def test_a_warmup_update_and_the_next_are_rsl_rl_ppos():
  """Update 1 trains the critic alone, rsl-rl's PPO under `runner.critic_only` at 3e-3 and the learners under
  `BatchedPPO.critic_only`; update 2 trains both networks at the run's adaptive rate. After update 1 the actors'
  weights are as they started, to the bit, and the rate is the run's 1e-3 again; after update 2 every weight is
  rsl-rl's. Adam's steps: the critic's parameters 2 × 8 mini-batches, the actor's 8, as torch counts them, so
  the actor's first step after the warm-up is bias-corrected as a first step."""
  torch.set_num_threads(1)
  cfg = TrainCfg(ppo=PpoCfg(**SMALL_PPO))
  steps, n = 8, 6
  g = torch.Generator().manual_seed(5)
  first, other = _rollout(g, n, steps), _rollout(g, n, steps)
  ref, mine, actor = _paired(cfg, n, steps, first[0])
  _collect(ref, mine, first, other)
  with runner_lib.critic_only(ref, 3e-3), mine.critic_only(3e-3):
    assert float(mine.learning_rate[1]) == ref.optimizer.param_groups[0]["lr"] == 3e-3
    _update_both(ref, mine, 11)
  # The weights, that is: the normaliser has counted the rollout, as in any update.
  for name, value in actor.named_parameters():
    assert torch.equal(ref.actor.state_dict()[name], value) and torch.equal(mine.actor.state_dict(1)[name], value), name
  assert ref.learning_rate == float(mine.learning_rate[1]) == float(mine.learning_rate[0]) == 1e-3
  _assert_networks_match(ref, mine, 1e-6)

  second, other = _rollout(g, n, steps), _rollout(g, n, steps)
  _collect(ref, mine, second, other)
  _update_both(ref, mine, 12)
  assert float(mine.learning_rate[1]) == ref.learning_rate != 1e-3
  _assert_networks_match(ref, mine, 1e-6)
  assert (mine.actor.state_dict(1)["mlp.0.weight"] - actor.state_dict()["mlp.0.weight"]).abs().max() > 1e-4
  saved = mine.optimizer.state_dict(1)["state"]
  # torch's state dict lists the parameters in the order they were first stepped: the critic's first here.
  torch_state = ref.optimizer.state_dict()["state"]
  torch_steps = [float(torch_state[i]["step"]) for i in sorted(torch_state)]
  n_actor = len(mine.actor.params)
  assert [float(saved[i]["step"]) for i in range(len(saved))] == torch_steps == [8.0] * n_actor + [16.0] * len(mine.critic.params)


def test_stacked_adam_is_torch_adam_and_its_state_loads_into_torch():
  """Two learners with their own rates step as two torch Adams, the first parameter without a gradient in the
  first step (torch then leaves it and its state alone); learner 1's state dict, with steps 2 and 3, loads into
  torch's Adam, which then steps on as the stacked one."""
  g = torch.Generator().manual_seed(0)
  params = [torch.randn(2, 5, 3, generator=g).requires_grad_(), torch.randn(2, 7, generator=g).requires_grad_()]
  lr = torch.tensor([1e-2, 3e-3], dtype=torch.float64)
  stacked = bp.BatchedAdam(params, lr)
  singles = [[p[k].detach().clone().requires_grad_() for p in params] for k in range(2)]
  adams = [torch.optim.Adam(singles[k], lr=float(lr[k])) for k in range(2)]
  for step in range(3):
    grads = [torch.randn(p.shape, generator=g) for p in params]
    if step == 0:
      grads[0] = None
    for p, grad in zip(params, grads):
      p.grad = None if grad is None else grad.clone()
    stacked.step()
    for k in range(2):
      for p, grad in zip(singles[k], grads):
        p.grad = None if grad is None else grad[k].clone()
      adams[k].step()
  for k in range(2):
    for p, single in zip(params, singles[k]):
      torch.testing.assert_close(p[k].detach(), single.detach(), rtol=0, atol=1e-7)
  saved = stacked.state_dict(1)
  assert [float(saved["state"][i]["step"]) for i in range(2)] == [2.0, 3.0]
  adams[1].load_state_dict(saved)
  grads = [torch.randn(p.shape, generator=g) for p in params]
  for p, single, grad in zip(params, singles[1], grads):
    p.grad, single.grad = grad.clone(), grad[1].clone()
  stacked.step()
  adams[1].step()
  for p, single in zip(params, singles[1]):
    torch.testing.assert_close(p[1].detach(), single.detach(), rtol=0, atol=1e-7)


# Learners and worlds ------------------------------------------------------------------------------------------


def test_learners_are_parsed_grouped_by_task_and_checked():
  learners = learners_lib.parse_learners(("cup-drink1", "airplane-fly1=p.pt", "cup-drink1=p.pt"))
  assert [learner.name for learner in learners] == ["expert_cup-drink1", "finetune_cup-drink1", "finetune_airplane-fly1"]
  assert len(learners_lib.parse_learners(("heldout43=p.pt",))) == 43
  with pytest.raises(MyoDexError, match="named twice"):
    learners_lib.parse_learners(("cup-drink1", "cup-drink1"))
  assert learners_lib.learner_seed(0, "cup-drink1") == learners_lib.learner_seed(0, "cup-drink1") != learners_lib.learner_seed(1, "cup-drink1")


@pytest.mark.parametrize("entries, worlds", [(("cup-drink1", "cup-drink1=p", "airplane-fly1"), [0] * 8 + [1] * 4), (("cup-drink1", "airplane-fly1"), [0] * 4 + [1] * 4)])
def test_every_learner_gets_its_block_of_worlds(entries, worlds):
  from myodex_warp.envs.myodex_env import assign_worlds

  cfg = learners_lib.LearnersCfg(env=EnvCfg(num_envs=4), learners=entries)
  env = learners_lib.group_env_cfg(cfg, learners_lib.parse_learners(entries))
  assert env.num_envs == len(worlds)
  assert assign_worlds(len(env.tasks), env.num_envs, env.task_weights, env.world_order).tolist() == worlds


def test_returns_are_summed_per_learner():
  returns = learners_lib.LearnerReturns(torch.tensor([0, 0, 1, 1]), 2)
  returns.add(torch.tensor([1.0, 2.0, 3.0, 4.0]), torch.tensor([False, True, False, False]))
  returns.add(torch.tensor([0.5, 0.5, 0.5, 0.5]), torch.tensor([True, False, False, True]))
  # Learner 0: episodes of 2 (world 1) and 1.5 (world 0); learner 1: one of 4.5 (world 3).
  assert returns.pop() == [(1.75, 2), (4.5, 1)]
  assert returns.pop() == [(None, 0), (None, 0)]


# Tiny runs ----------------------------------------------------------------------------------------------------


def _cfg(log_root, name: str, learners: tuple[str, ...], **runner) -> learners_lib.LearnersCfg:
  return learners_lib.LearnersCfg(
    env=EnvCfg(num_envs=WORLDS, device="cpu", physics=PhysicsCfg(backend="mujoco", nthread=1)),
    ppo=PpoCfg(learning_rate=1e-3, schedule="adaptive", num_mini_batches=4, num_learning_epochs=2),
    runner=RunnerCfg(num_steps_per_env=STEPS, max_iterations=ITERATIONS, save_interval=1, log_root=str(log_root), run_name=name, **runner),
    learners=learners,
    device="cpu",
  )


@pytest.fixture(scope="module")
def alone(runs):
  torch.set_num_threads(1)
  return learners_lib.train_learners(_cfg(runs, "alone", ("airplane-fly1",)))


@pytest.fixture(scope="module")
def group(runs, alone):
  prior = alone.run_dirs["expert_airplane-fly1"] / "latest.pt"
  return learners_lib.train_learners(_cfg(runs, "group", ("cup-drink1", "airplane-fly1", f"cup-drink1={prior}")))


@pytest.mark.slow
def test_a_learner_in_a_group_trains_as_alone(alone, group):
  """About a minute on 2 cores (two tiny runs): the same weights, normalisers, optimiser state and metrics."""
  name = "expert_airplane-fly1"
  a = runner_lib.load_checkpoint(alone.run_dirs[name] / "latest.pt")
  b = runner_lib.load_checkpoint(group.run_dirs[name] / "latest.pt")
  for key in ("actor_state_dict", "critic_state_dict"):
    for param, value in a[key].items():
      assert torch.equal(value, b[key][param]), f"{key} {param}"
  for param, state in a["optimizer_state_dict"]["state"].items():
    assert torch.equal(state["exp_avg_sq"], b["optimizer_state_dict"]["state"][param]["exp_avg_sq"])
  timing = {"wall_time", "samples_per_s", "collect_s", "update_s", "buffers"}
  strip = lambda r: {k: v for k, v in r.items() if k not in timing}  # noqa: E731
  solo, member = runner_lib.read_jsonl(alone.run_dirs[name] / "metrics.jsonl"), runner_lib.read_jsonl(group.run_dirs[name] / "metrics.jsonl")
  assert [strip(r) for r in solo] == [strip(r) for r in member]
  # A different learner of the group did learn something else.
  other = runner_lib.load_checkpoint(group.run_dirs["expert_cup-drink1"] / "latest.pt")
  assert not torch.equal(other["actor_state_dict"]["mlp.0.weight"], b["actor_state_dict"]["mlp.0.weight"])


@pytest.mark.slow
def test_each_learner_writes_a_single_task_run(group):
  for name, run_dir in group.run_dirs.items():
    records = runner_lib.read_jsonl(run_dir / "metrics.jsonl")
    assert [r["iteration"] for r in records] == list(range(1, ITERATIONS + 1))
    assert [r["samples"] for r in records] == [WORLDS * STEPS * i for i in range(1, ITERATIONS + 1)]
    assert set(records[-1]) == METRIC_KEYS
    data = runner_lib.load_checkpoint(run_dir / "latest.pt")
    task = name.split("_", 1)[1]
    assert data["iter"] == ITERATIONS and data["infos"]["tasks"] == [task] and data["infos"]["kind"] == name.split("_")[0]
    assert data["infos"]["env"]["num_envs"] == WORLDS and tuple(data["infos"]["env"]["tasks"]) == (task,)
    assert set(records[-1]["tasks"]) <= {task}
    saved = runner_lib.from_dict(TrainCfg, json.loads((run_dir / "config.json").read_text()))
    assert saved.env.tasks == (task,) and saved.kind == data["infos"]["kind"]
    recorded = json.loads((run_dir / "versions.json").read_text())
    assert "git" in recorded and recorded["hardware"].endswith(f", {os.cpu_count()} cores")
    assert (run_dir / "model_1.pt").is_file() and (run_dir / "curve.png").is_file()


@pytest.mark.slow
def test_a_finetuning_learner_starts_from_its_prior(alone, group):
  """Its normalisers continue the prior's: their sample count is the prior's plus its own."""
  prior = runner_lib.load_checkpoint(alone.run_dirs["expert_airplane-fly1"] / "latest.pt")
  tuned = runner_lib.load_checkpoint(group.run_dirs["finetune_cup-drink1"] / "latest.pt")
  scratch = runner_lib.load_checkpoint(group.run_dirs["expert_cup-drink1"] / "latest.pt")
  own = WORLDS * STEPS * ITERATIONS
  assert int(prior["actor_state_dict"]["obs_normalizer.count"]) == own
  assert int(tuned["actor_state_dict"]["obs_normalizer.count"]) == 2 * own
  assert int(scratch["actor_state_dict"]["obs_normalizer.count"]) == own
  summary = json.loads((group.run_dirs["finetune_cup-drink1"] / "finetune.json").read_text())
  assert summary["task"] == "cup-drink1" and summary["prior"].endswith("latest.pt") and summary["final"]["iteration"] == ITERATIONS


@pytest.mark.slow
def test_myodex_eval_loads_a_learners_checkpoint(group, tmp_path):
  docs = evaluate(group.run_dirs["finetune_cup-drink1"] / "latest.pt", episodes=2, out_dir=tmp_path)
  doc = docs[0.0]
  assert doc["kind"] == "finetune" and doc["iterations"] == ITERATIONS and set(doc["tasks"]) == {"cup-drink1"}
  assert doc["tasks"]["cup-drink1"]["episodes"] >= 2


@pytest.mark.slow
def test_a_group_resumes_and_a_learner_resumes_alone(runs, group):
  """The group continues every learner from their common checkpoint; the single-task runner continues one."""
  resumed = learners_lib.train_learners(dataclasses.replace(_cfg(runs, "group", ()), resume=str(group.group_dir), runner=RunnerCfg(max_iterations=ITERATIONS + 1)))
  for run_dir in resumed.run_dirs.values():
    assert [r["iteration"] for r in runner_lib.read_jsonl(run_dir / "metrics.jsonl")] == [1, 2, 3]
    resume = json.loads((run_dir / "versions.json").read_text())["resumes"][0]
    assert resume["iteration"] == ITERATIONS and resume["hardware"].endswith(f", {os.cpu_count()} cores")
  learner_dir = resumed.run_dirs["expert_airplane-fly1"]
  result = runner_lib.train(TrainCfg(resume=str(learner_dir), runner=RunnerCfg(max_iterations=ITERATIONS + 2)))
  assert result.progress.iteration == ITERATIONS + 2
  assert [r["iteration"] for r in runner_lib.read_jsonl(learner_dir / "metrics.jsonl")] == [1, 2, 3, 4]


def test_a_group_over_a_used_directory_is_refused(tmp_path):
  (tmp_path / "g").mkdir()
  (tmp_path / "g" / "config.json").write_text("{}")
  with pytest.raises(MyoDexError, match="already holds a group"):
    learners_lib.train_learners(_cfg(tmp_path, "g", ("cup-drink1",)))
  assert not (tmp_path / "g" / "expert_cup-drink1").exists()
  assert (tmp_path / "g" / "config.json").read_text() == "{}"


@pytest.mark.slow
def test_learners_with_a_prior_start_from_the_given_noise(runs, alone):
  """--noise-std sets the action noise of the learners with a prior, not of those from scratch; one update of 8
  Adam steps at a fixed rate of 1e-3 moves a log-std by at most about 0.008."""
  prior = alone.run_dirs["expert_airplane-fly1"] / "latest.pt"
  cfg = _cfg(runs, "noise", ("cup-drink1", f"airplane-fly1={prior}"))
  cfg = dataclasses.replace(
    cfg, noise_std=0.05, ppo=dataclasses.replace(cfg.ppo, schedule="fixed"), runner=dataclasses.replace(cfg.runner, max_iterations=1)
  )
  result = learners_lib.train_learners(cfg)
  log_std = lambda path: runner_lib.load_checkpoint(path)["actor_state_dict"]["distribution.log_std_param"]  # noqa: E731
  assert torch.all((log_std(prior) - math.log(0.05)).abs() > 1.0)
  tuned = log_std(result.run_dirs["finetune_airplane-fly1"] / "latest.pt")
  assert torch.all((tuned - math.log(0.05)).abs() < 0.02)
  scratch = log_std(result.run_dirs["expert_cup-drink1"] / "latest.pt")
  assert torch.all((scratch - math.log(cfg.ppo.init_noise_std)).abs() < 0.02)
  recorded = json.loads((result.run_dirs["finetune_airplane-fly1"] / "config.json").read_text())
  assert recorded["noise_std"] == 0.05


@pytest.mark.slow
def test_a_learner_from_a_student_takes_its_actor_and_a_fresh_critic(runs, alone, tmp_path, monkeypatch):
  """A distilled student has no critic (train/distill.py writes the actor alone): its learner starts from the
  student's actor, and its critic is the one its seed initialises, the same as the scratch learner's of its task."""
  data = runner_lib.load_checkpoint(alone.run_dirs["expert_airplane-fly1"] / "latest.pt")
  student = {"actor_state_dict": data["actor_state_dict"], "iter": data["iter"], "infos": {**data["infos"], "kind": "student"}}
  path = runner_lib.atomic_save(student, tmp_path / "student.pt")
  started = {}
  load_start = learners_lib._load_start

  def recording_load_start(alg, env, learners, *args):
    progress = load_start(alg, env, learners, *args)
    started["index"] = {learner.name: i for i, learner in enumerate(learners)}
    started["actor"] = {k: t.clone() for k, t in {**alg.actor.params, **alg.actor.buffers}.items()}
    started["critic"] = {k: t.clone() for k, t in {**alg.critic.params, **alg.critic.buffers}.items()}
    return progress

  monkeypatch.setattr(learners_lib, "_load_start", recording_load_start)
  cfg = _cfg(runs, "student", ("airplane-fly1", f"airplane-fly1={path}"))
  learners_lib.train_learners(dataclasses.replace(cfg, runner=dataclasses.replace(cfg.runner, max_iterations=1)))
  tuned, scratch = started["index"]["finetune_airplane-fly1"], started["index"]["expert_airplane-fly1"]
  for key, tensor in student["actor_state_dict"].items():
    assert torch.equal(started["actor"][key][tuned], tensor), f"actor.{key}"
  assert not torch.equal(started["actor"]["mlp.0.weight"][scratch], started["actor"]["mlp.0.weight"][tuned])
  for key, tensor in started["critic"].items():
    assert torch.equal(tensor[tuned], tensor[scratch]), f"critic.{key}"


@pytest.mark.slow
def test_a_frozen_actor_normalizer_stays_the_priors_in_the_learners_with_one(runs, alone):
  """--ppo.freeze-actor-normalizer: after two iterations the prior learner's actor normaliser is the prior's to
  the bit, its critic's has counted its samples, and the scratch learner beside it has fitted its own."""
  prior = alone.run_dirs["expert_airplane-fly1"] / "latest.pt"
  cfg = _cfg(runs, "frozen", ("cup-drink1", f"cup-drink1={prior}"))
  result = learners_lib.train_learners(dataclasses.replace(cfg, ppo=dataclasses.replace(cfg.ppo, freeze_actor_normalizer=True)))
  start = runner_lib.load_checkpoint(prior)
  tuned = runner_lib.load_checkpoint(result.run_dirs["finetune_cup-drink1"] / "latest.pt")
  scratch = runner_lib.load_checkpoint(result.run_dirs["expert_cup-drink1"] / "latest.pt")
  own = WORLDS * STEPS * ITERATIONS
  for key in ("obs_normalizer._mean", "obs_normalizer._var", "obs_normalizer._std", "obs_normalizer.count"):
    assert torch.equal(tuned["actor_state_dict"][key], start["actor_state_dict"][key]), key
  assert int(tuned["critic_state_dict"]["obs_normalizer.count"]) == int(start["critic_state_dict"]["obs_normalizer.count"]) + own
  assert int(scratch["actor_state_dict"]["obs_normalizer.count"]) == own


@pytest.mark.slow
def test_a_critic_warmup_holds_every_learners_actor(runs, alone):
  """--ppo.critic-warmup 1 at 3e-3, frozen actor normaliser: after iteration 1 the prior learner's actor is the
  prior's to the bit, its Adam state holds the critic's parameters alone (8 steps: 2 epochs × 4 mini-batches)
  and its rate is the run's 1e-3 again; after iteration 2 the actor has moved and taken 8 steps, the critic 16.
  The scratch learner warms up as well."""
  prior = alone.run_dirs["expert_airplane-fly1"] / "latest.pt"
  cfg = _cfg(runs, "warmup", ("cup-drink1", f"cup-drink1={prior}"))
  ppo = dataclasses.replace(cfg.ppo, critic_warmup=1, critic_warmup_learning_rate=3e-3, freeze_actor_normalizer=True)
  result = learners_lib.train_learners(dataclasses.replace(cfg, ppo=ppo))
  start = runner_lib.load_checkpoint(prior)
  weights = lambda state: sum(not key.startswith("obs_normalizer") for key in state)  # noqa: E731
  n_actor, n_critic = weights(start["actor_state_dict"]), weights(start["critic_state_dict"])
  for name in ("finetune_cup-drink1", "expert_cup-drink1"):
    warm = runner_lib.load_checkpoint(result.run_dirs[name] / "model_1.pt")
    state = warm["optimizer_state_dict"]["state"]
    assert sorted(state) == list(range(n_actor, n_actor + n_critic)), name
    assert {float(s["step"]) for s in state.values()} == {8.0}
    assert warm["optimizer_state_dict"]["param_groups"][0]["lr"] == 1e-3
    last = runner_lib.load_checkpoint(result.run_dirs[name] / "model_2.pt")
    steps = [float(s["step"]) for _, s in sorted(last["optimizer_state_dict"]["state"].items())]
    assert steps == [8.0] * n_actor + [16.0] * n_critic, name
    assert not torch.equal(last["actor_state_dict"]["mlp.0.weight"], warm["actor_state_dict"]["mlp.0.weight"])
  tuned = runner_lib.load_checkpoint(result.run_dirs["finetune_cup-drink1"] / "model_1.pt")
  for key, value in start["actor_state_dict"].items():
    assert torch.equal(tuned["actor_state_dict"][key], value), key
  assert not torch.equal(tuned["critic_state_dict"]["mlp.0.weight"], start["critic_state_dict"]["mlp.0.weight"])


@pytest.mark.slow
def test_every_learner_writes_a_checkpoint_at_each_budget(runs):
  """Three iterations, a checkpoint every 10, a budget just past the first iteration's samples: each learner,
  from scratch too, writes model_2.pt (the budget) and model_3.pt (the end)."""
  cfg = _cfg(runs, "budgets", ("cup-drink1", "airplane-fly1"))
  runner = dataclasses.replace(cfg.runner, max_iterations=3, save_interval=10)
  result = learners_lib.train_learners(dataclasses.replace(cfg, runner=runner, budgets=(WORLDS * STEPS + 1,)))
  for run_dir in result.run_dirs.values():
    assert sorted(path.name for path in run_dir.glob("model_*.pt")) == ["model_2.pt", "model_3.pt"]


def test_learners_refuse_a_bad_noise_std_before_writing(tmp_path):
  cfg = dataclasses.replace(_cfg(tmp_path, "g", ("cup-drink1",)), noise_std=-0.1)
  with pytest.raises(MyoDexError, match=r"noise_std -0.1 is not a standard deviation"):
    learners_lib.train_learners(cfg)
  assert not (tmp_path / "g").exists()
