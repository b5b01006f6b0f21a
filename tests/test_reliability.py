"""Faults a user can meet and what they see; docs/reliability.md lists each fault with the test that provokes it.

Bad input from the command line ends in one line naming the bad value and what is accepted, with a non-zero
exit code and no traceback. A training run killed with SIGKILL resumes from its last complete checkpoint.
Worlds that blow up do not stop training; contact buffers that are too small are reported. The same seed on the
CPU gives the same rewards bit for bit, and concurrent runs keep to their own run directories.

Faults already provoked elsewhere are cited in docs/reliability.md rather than repeated here.
"""

from __future__ import annotations

import dataclasses
import io
import json
import math
import random
import re
import shutil
import subprocess
import sys
import time
from pathlib import Path

import mujoco
import mujoco_warp
import numpy as np
import pytest
import torch

from myodex_warp.envs.config import EnvCfg
from myodex_warp.envs.myodex_env import NU, MyoDexEnv
from myodex_warp.errors import MyoDexError
from myodex_warp.sim import assets, scene
from myodex_warp.sim import physics as physics_lib
from myodex_warp.sim import mixed as mixed_lib
from myodex_warp.sim.physics import MujocoPhysics, PhysicsCfg, WarpPhysics, make_physics
from myodex_warp.tasks import registry
from myodex_warp.training import runner as runner_lib
from myodex_warp.training.config import TrainCfg, cpu_preset
from tiny_runs import ROOT, STEPS, TASKS, tiny_args

NUM_ENVS = 4
SAMPLES = NUM_ENVS * STEPS


def train_args(log_root: Path, run_name: str, iterations: int, tasks: tuple[str, ...] = TASKS) -> list[str]:
  """Flags of a tiny training run that saves a checkpoint every iteration."""
  return tiny_args(log_root, run_name, tasks, iterations, num_envs=NUM_ENVS, save_interval=1)


def tiny_cfg(log_root: Path, run_name: str, iterations: int) -> TrainCfg:
  """The config of `train_args` for runs in this process."""
  cfg = cpu_preset(TASKS)
  cfg.env.num_envs, cfg.env.physics.nthread = NUM_ENVS, 2
  cfg.runner.num_steps_per_env, cfg.runner.max_samples, cfg.runner.max_iterations = STEPS, 0, iterations
  cfg.runner.log_root, cfg.runner.run_name = str(log_root), run_name
  return cfg


def run(*args: str, timeout: float = 120) -> subprocess.CompletedProcess:
  """Runs `args` (a `myodex` command or a train script) in the project root."""
  command = [sys.executable, *args] if args[0].endswith(".py") else [sys.executable, "-m", "myodex_warp", *args]
  return subprocess.run(command, cwd=ROOT, capture_output=True, text=True, timeout=timeout)


def assert_one_line_error(out: subprocess.CompletedProcess, code: int, prefix: str, *fragments: str) -> None:
  assert out.returncode == code, out.stderr[-2000:]
  assert "Traceback" not in out.stderr, out.stderr[-2000:]
  lines = out.stderr.strip().splitlines()
  assert len(lines) == 1 and lines[0].startswith(prefix), out.stderr[-2000:]
  for fragment in fragments:
    assert fragment in lines[0], lines[0]


# Bad input ----------------------------------------------------------------------------------------------------


def test_unknown_object_names_the_accepted_ones():
  with pytest.raises(MyoDexError, match=r"unknown object 'nope'; accepted: .*airplane.*wineglass"):
    scene.scene_path("nope")


def test_train_script_refuses_an_unknown_task_before_writing_a_run(tmp_path):
  out = run("train/multitask.py", *train_args(tmp_path, "bad", 1, tasks=("nope",)))
  assert_one_line_error(out, 1, "error: unknown task 'nope'; accepted: airplane-fly1")
  assert not (tmp_path / "bad").exists()


@pytest.mark.parametrize("fault", ["missing", "truncated", "wrong shape"])
def test_cli_reference_faults(fault, tmp_path):
  """`myodex info` on a cache whose cup-drink1 reference is broken; every other file links to the real cache."""
  real = assets.fetch()
  shadow = tmp_path / "cache" / real.name
  shutil.copytree(real, shadow, copy_function=lambda src, dst: Path(dst).symlink_to(src))
  reference = shadow / "myosuite/envs/myo/myodm/data" / registry.get_task("cup-drink1").reference
  good = reference.read_bytes()
  reference.unlink()
  if fault == "truncated":
    reference.write_bytes(good[:500])
  elif fault == "wrong shape":
    data = dict(np.load(io.BytesIO(good)))
    data["robot"] = data["robot"][:, :20]
    with open(reference, "wb") as f:
      np.savez(f, **data)
  expected = {"missing": "does not exist", "truncated": "corrupt or truncated", "wrong shape": "expected ("}[fault]
  out = run("info", "cup-drink1", "--cache-dir", str(tmp_path / "cache"))
  assert_one_line_error(out, 2, "myodex: error: ", reference.name, expected)


def test_cli_refuses_an_archive_with_a_wrong_checksum(tmp_path):
  manifest = assets.load_manifest()
  (tmp_path / manifest.filename).write_bytes(b"not the wheel")
  out = run("assets", "fetch", "--cache-dir", str(tmp_path))
  assert_one_line_error(out, 2, "myodex: error: ", manifest.filename, f"expected {manifest.sha256}", "Delete it")


def test_cli_device_errors(tmp_path):
  out = run("rollout", "--device", "cuda:7", "--out", str(tmp_path / "r.npz"))
  assert_one_line_error(out, 2, "myodex: error: device 'cuda:7'", "accepted: cpu")
  out = run("train/multitask.py", *train_args(tmp_path, "tpu", 1), "--device", "tpu")
  assert_one_line_error(out, 1, "error: unknown device 'tpu'; accepted: cpu, cuda, cuda:N")
  assert not (tmp_path / "tpu").exists()
  if not torch.cuda.is_available():
    out = run("rollout", "--device", "cuda", "--out", str(tmp_path / "r.npz"))
    assert_one_line_error(out, 2, "myodex: error: device 'cuda' is not available here (no CUDA GPU found); accepted: cpu")


# Concurrent runs, and checkpoints that do not fit --------------------------------------------------------------


@pytest.fixture(scope="module")
def concurrent_runs(tmp_path_factory) -> Path:
  """Two tiny training runs started at once under one log root, each in its own run directory."""
  root = tmp_path_factory.mktemp("concurrent")
  procs = [
    subprocess.Popen(
      [sys.executable, "train/multitask.py", *train_args(root, name, 2)], cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True
    )
    for name in ("a", "b")
  ]
  for proc in procs:
    output = proc.communicate(timeout=240)[0]
    assert proc.returncode == 0, output[-2000:]
  return root


def test_concurrent_runs_keep_their_own_directories(concurrent_runs):
  for name in ("a", "b"):
    run_dir = concurrent_runs / name
    records = runner_lib.read_jsonl(run_dir / "metrics.jsonl")
    assert [(r["iteration"], r["samples"]) for r in records] == [(1, SAMPLES), (2, 2 * SAMPLES)]
    assert sorted(p.name for p in run_dir.glob("*.pt")) == ["latest.pt", "model_1.pt", "model_2.pt"]
    assert len(list(run_dir.glob("events.out.tfevents.*"))) == 1
    assert json.loads((run_dir / "config.json").read_text())["runner"]["run_name"] == name


def test_runs_started_in_the_same_second_get_their_own_directories(tmp_path, monkeypatch):
  monkeypatch.setattr(time, "strftime", lambda _fmt: "20270101_000000")
  cfg = cpu_preset(TASKS)
  cfg.runner.log_root = str(tmp_path)
  dirs = [runner_lib._new_run_dir(cfg) for _ in range(3)]
  assert [d.name for d in dirs] == ["prior_20270101_000000", "prior_20270101_000000_1", "prior_20270101_000000_2"]


def test_a_run_directory_in_use_is_refused(tmp_path):
  lock = runner_lib._claim(tmp_path)
  with pytest.raises(MyoDexError, match="is in use by another training process"):
    runner_lib._claim(tmp_path)
  lock.close()
  runner_lib._claim(tmp_path).close()


def _altered_checkpoint(run_dir: Path, path: Path, **infos) -> Path:
  data = runner_lib.load_checkpoint(run_dir / "latest.pt")
  data["infos"].update(infos)
  return runner_lib.atomic_save(data, path)


def test_eval_refuses_a_checkpoint_that_does_not_fit(concurrent_runs, tmp_path):
  bad_obs = _altered_checkpoint(concurrent_runs / "a", tmp_path / "obs.pt", obs_dims={"policy": 100, "critic": 100})
  out = run("eval", "--checkpoint", str(bad_obs), "--tasks", "cup-drink1", "--episodes", "1", "--json", str(tmp_path / "eval"))
  assert_one_line_error(out, 2, f"myodex: error: {bad_obs}: the checkpoint's 'policy' observation has size 100 but the environment's has")
  bad_actions = _altered_checkpoint(concurrent_runs / "a", tmp_path / "actions.pt", num_actions=40)
  out = run("eval", "--checkpoint", str(bad_actions), "--tasks", "cup-drink1", "--episodes", "1", "--json", str(tmp_path / "eval"))
  assert_one_line_error(out, 2, "myodex: error: ", "the checkpoint has 40 actions but the environment has 45")
  out = run("eval", "--checkpoint", str(tmp_path / "none.pt"))
  assert_one_line_error(out, 2, f"myodex: error: checkpoint '{tmp_path / 'none.pt'}' does not exist")
  truncated = tmp_path / "truncated.pt"
  truncated.write_bytes((concurrent_runs / "a" / "latest.pt").read_bytes()[:1000])
  out = run("eval", "--checkpoint", str(truncated))
  assert_one_line_error(out, 2, f"myodex: error: checkpoint '{truncated}' is corrupt or truncated")


def test_finetune_refuses_a_prior_that_does_not_fit(concurrent_runs, tmp_path):
  bad = _altered_checkpoint(concurrent_runs / "b", tmp_path / "obs.pt", obs_dims={"policy": 100, "critic": 100})
  out = run("train/finetune.py", *train_args(tmp_path, "finetune", 1, tasks=("airplane-lift",)), "--prior", str(bad))
  assert_one_line_error(out, 1, f"error: prior {bad}: the checkpoint's 'policy' observation has size 100")


# A run killed hard --------------------------------------------------------------------------------------------


def test_killed_run_resumes_from_its_last_complete_checkpoint(tmp_path):
  run_dir = tmp_path / "killed"
  with open(tmp_path / "log.txt", "w") as log:
    proc = subprocess.Popen([sys.executable, "train/multitask.py", *train_args(tmp_path, "killed", 40)], cwd=ROOT, stdout=log, stderr=log)
  metrics = run_dir / "metrics.jsonl"
  deadline = time.monotonic() + 120
  while not (metrics.exists() and len(metrics.read_text().splitlines()) >= 2):
    assert proc.poll() is None, (tmp_path / "log.txt").read_text()[-2000:]
    assert time.monotonic() < deadline, "the run did not finish two iterations in 120 s"
    time.sleep(0.02)
  # A random moment within the next iteration or so: before, during or after an append or a checkpoint write.
  delay = random.uniform(0.0, 1.5)
  time.sleep(delay)
  proc.kill()
  assert proc.wait(timeout=30) == -9

  lines = metrics.read_text().splitlines()
  records = [json.loads(line) for line in lines]
  iterations = {p.name: torch.load(p, map_location="cpu", weights_only=False)["infos"]["iteration"] for p in run_dir.glob("*.pt")}
  stopped = iterations.pop("latest.pt")
  # An iteration appends its metrics line, then writes model_<it>.pt, then latest.pt: the run may have died
  # between any two of them, so one iteration past latest.pt may be on disk, each file complete.
  assert iterations == {f"model_{i}.pt": i for i in range(1, len(iterations) + 1)}, (delay, iterations)
  assert len(iterations) in (stopped, stopped + 1), (delay, stopped, iterations)
  assert [r["iteration"] for r in records] in ([*range(1, stopped + 1)], [*range(1, stopped + 2)]), (delay, lines)

  total = stopped + 2
  out = run("train/multitask.py", *train_args(tmp_path, "killed", total), "--resume", "latest", timeout=240)
  assert out.returncode == 0, out.stderr[-2000:]
  assert f"resuming {run_dir} at iteration {stopped}, {stopped * SAMPLES} samples" in out.stdout
  records = runner_lib.read_jsonl(metrics)
  assert [(r["iteration"], r["samples"]) for r in records] == [(i, i * SAMPLES) for i in range(1, total + 1)]
  data = runner_lib.load_checkpoint(run_dir / "latest.pt")
  assert (data["iter"], data["infos"]["iteration"], data["infos"]["samples"]) == (total, total, total * SAMPLES)


# Worlds that blow up, and buffers that overflow ----------------------------------------------------------------


def test_training_carries_on_when_a_world_blows_up(tmp_path, monkeypatch):
  """A NaN velocity injected in one world mid-iteration: the env resets and counts it, PPO sees finite values."""
  envs = []
  step = MyoDexEnv.step

  def blowing_up_step(self, actions):
    envs.append(self)
    if len(envs) == 5:
      self.physics.qvel[1] = float("nan")
    return step(self, actions)

  monkeypatch.setattr(MyoDexEnv, "step", blowing_up_step)
  monkeypatch.chdir(tmp_path)  # MuJoCo writes its instability warnings to MUJOCO_LOG.TXT in the working directory.
  result = runner_lib.train(tiny_cfg(tmp_path, "nan", 2))
  assert result.progress.iteration == 2 and float(envs[-1].nonfinite_total) == 1.0
  records = runner_lib.read_jsonl(result.run_dir / "metrics.jsonl")
  assert [r["iteration"] for r in records] == [1, 2] and all(math.isfinite(r["step_reward"]) for r in records)
  actor = runner_lib.load_checkpoint(result.checkpoint)["actor_state_dict"]
  assert all(torch.isfinite(v).all() for v in actor.values())


def test_training_reports_overflowing_buffers(tmp_path, capsys):
  cfg = tiny_cfg(tmp_path, "overflow", 2)
  cfg.env.physics = PhysicsCfg(backend="warp", nconmax=2, njmax=10)
  with pytest.warns(UserWarning) as caught:
    result = runner_lib.train(cfg)
  messages = [str(w.message) for w in caught]
  assert any(re.search(r"buffers overflowed .* physics.nconmax \(now 2 per world\).*--env.physics.nconmax", m) for m in messages)
  # Before the first iteration, the reference grasps of both tasks were found short of the 10 rows.
  for task in TASKS:
    pattern = rf"the reference grasps of {task} need \d+ constraint rows a world with several contacts per pair, more than the 10 that physics.njmax"
    assert any(re.search(pattern, m) for m in messages), task
  assert [r["overflowed"] for r in runner_lib.read_jsonl(result.run_dir / "metrics.jsonl")] == [True, True]
  lines = [line for line in capsys.readouterr().out.splitlines() if line.startswith("it ")]
  assert len(lines) == 2 and all(line.endswith("  physics buffers overflowed") for line in lines)


def test_short_buffers_names_the_tasks_whose_reference_grasps_they_cannot_hold():
  from myodex_warp.sim.grasp_buffers import short_buffers
  from myodex_warp.training.config import gpu_preset

  # MuJoCo C's counts at the reference frames, ccd_iterations 16 (test_bench.py's buffers test): teapot-pour2 needs
  # 555 rows and 98 contacts with one contact per pair, cup-drink1 403 and 75, wineglass-toast1 614 and 124 with
  # several. The gpu preset gives 480 rows with one contact, 960 with several, and 64 contact slots a world.
  scenes = [scene.load_task(name) for name in ("teapot-pour2", "cup-drink1", "wineglass-toast1")]
  preset = gpu_preset().env.physics
  rows, contacts = short_buffers(scenes, np.array([0, 1, 1, 1]), preset)
  assert rows.startswith("the reference grasps of teapot-pour2 need 555 constraint rows a world with one contact per pair, more than the 480")
  assert rows.endswith("raise --env.physics.njmax to at least 555 (myodex buffers counts them)")
  # (98 + 3 × 75) / 4 contacts a world.
  assert contacts.startswith("the reference grasps of the batch need 80.8 contacts a world on average, more than the 64 slots")
  assert contacts.endswith("raise --env.physics.nconmax to at least 81 (myodex buffers counts them)")
  assert short_buffers(scenes, np.array([1, 1]), dataclasses.replace(preset, nconmax=75)) == []
  (several,) = short_buffers(scenes, np.array([2]), dataclasses.replace(preset, nconmax=124, multiccd_njmax=613))
  assert "wineglass-toast1 need 614 constraint rows a world with several contacts per pair, more than the 613 that physics.multiccd_njmax" in several
  assert short_buffers(scenes, np.array([2]), dataclasses.replace(preset, nconmax=124, multiccd_njmax=614)) == []


def _wineglass_physics(cfg: PhysicsCfg) -> tuple[WarpPhysics | MujocoPhysics, scene.TaskScene]:
  """One world of wineglass-drink2 after one control step from its pre-grasp, zero controls (`cfg.backend`'s)."""
  task = scene.load_task("wineglass-drink2")
  physics = make_physics(mixed_lib.build_mixed((task.task.object,), np.zeros(1, dtype=int)), "cpu", cfg)
  physics.set_state(torch.ones(1, dtype=torch.bool), torch.tensor(task.qpos_init)[None], torch.zeros(1, task.model.nv))
  physics.step()
  return physics, task


def test_tiny_contact_buffers_are_reported():
  physics = _wineglass_physics(PhysicsCfg(backend="warp", nconmax=2, njmax=10))[0]
  with pytest.warns(UserWarning, match="buffers overflowed"):
    overflow = physics.overflow()
  assert overflow.overflowed
  assert any("physics.nconmax (now 2 per world)" in m and "physics.njmax (now 10)" in m for m in overflow.messages)
  assert overflow.nefc_max > 10 and f"the busiest world needed {overflow.nefc_max} constraint rows" in overflow.messages[0]


def test_warp_reports_the_busiest_physics_step_since_the_last_report():
  # An airplane's and a wineglass's world, one control step of seeded controls from their pre-grasps. The
  # reference steps the same state one physics step at a time and reads MuJoCo Warp's counters after each;
  # Warp's CPU device computes both alike to the last bit.
  mixed = mixed_lib.build_mixed(("airplane", "wineglass"), np.array([0, 1]))
  qpos, ctrl = _two_object_state(mixed)
  cfg = PhysicsCfg(backend="warp")
  reference = _stepped(WarpPhysics(mixed, "cpu", cfg), qpos, ctrl[:0])
  reference.ctrl.copy_(ctrl[0])
  counts = []
  for _ in range(cfg.nsubstep):
    mujoco_warp.step(reference.m, reference.d)
    counts.append([int(reference.d.ncollision.numpy()[0]), int(reference.d.nacon.numpy()[0]), *reference.d.nefc.numpy()])
  counts = np.array(counts)
  peaks = counts.max(axis=0)
  # The first physics step from the pre-grasps has the most contacts, so the last step's counters fall short.
  assert peaks[1] > counts[-1, 1]
  physics = _stepped(WarpPhysics(mixed, "cpu", cfg), qpos, ctrl[:1])
  np.testing.assert_array_equal(physics._peaks[2].numpy(), peaks[2:])
  report = physics.overflow()
  assert (report.ncollision_max, report.ncon_max, report.nefc_max) == (peaks[0], peaks[1], peaks[2:].max())
  assert report.counts() == {"ncon_max": peaks[1], "nefc_max": peaks[2:].max(), "ncollision_max": peaks[0]}
  # A report clears the peaks: the next one covers only the steps after it.
  assert physics.overflow().counts() == {"ncon_max": 0, "nefc_max": 0, "ncollision_max": 0}


def test_an_overflowing_group_is_named_with_the_option_that_sizes_its_rows():
  mixed = mixed_lib.build_mixed(("airplane", "wineglass"), np.array([0, 1, 0, 1, 0]))
  qpos, ctrl = _two_object_state(mixed)
  cfg = PhysicsCfg(backend="warp", multiccd=False, multiccd_objects=("wineglass",), multiccd_njmax=10)
  grouped = make_physics(mixed, "cpu", cfg)
  assert [g.d.njmax for g in grouped.groups] == [600, 10]
  with pytest.warns(UserWarning, match=r"in the worlds of wineglass \(NEFC\)"):
    report = _stepped(grouped, qpos, ctrl[:1]).overflow()
  assert report.overflowed and list(report.groups) == ["one_contact", "multiccd_objects"]
  one, several = report.groups.values()
  assert not one.overflowed and several.overflowed and one.messages == [] and report.messages == several.messages
  # The counters go on past the buffer, so the report says how many rows the glass's worlds needed.
  assert several.nefc_max > 10 and "physics.multiccd_njmax (now 10)" in several.messages[0]
  assert f"the busiest world needed {several.nefc_max} constraint rows" in several.messages[0]
  assert report.nefc_max == max(one.nefc_max, several.nefc_max) and report.ncon_max == one.ncon_max + several.ncon_max
  counts = report.counts()
  assert counts["groups"]["multiccd_objects"] == {**several.counts(), "overflowed": True}
  assert counts["groups"]["one_contact"]["overflowed"] is False


def test_buffers_sized_from_the_measured_maxima_do_not_overflow():
  physics, task = _wineglass_physics(PhysicsCfg(backend="warp"))
  measured = physics.overflow()
  assert not measured.overflowed
  # MuJoCo C stepping the same state sees the same contacts, up to float32 round-off in MuJoCo Warp.
  d = mujoco.MjData(task.model)
  d.qpos[:] = task.qpos_init
  mujoco.mj_step(task.model, d, nstep=physics.cfg.nsubstep)
  assert measured.ncon_max >= 0.9 * d.ncon and measured.nefc_max >= 0.9 * d.nefc, (measured, d.ncon, d.nefc)
  # The recipe of docs/reliability.md: the measured maxima with a margin of one half (ncon_max is a total over worlds).
  sized = PhysicsCfg(backend="warp", nconmax=math.ceil(1.5 * measured.ncon_max / physics.nworld), njmax=math.ceil(1.5 * measured.nefc_max))
  assert not _wineglass_physics(sized)[0].overflow().overflowed


def test_ccd_block_dim_reaches_mujoco_warp_and_leaves_the_physics_alone():
  default, _ = _wineglass_physics(PhysicsCfg(backend="warp"))
  wide, _ = _wineglass_physics(PhysicsCfg(backend="warp", ccd_block_dim=128))
  assert default.m.block_dim.convex_ccd == 64 and wide.m.block_dim.convex_ccd == 128
  # Warp runs CPU kernels one thread at a time whatever the block, so the step is the same to the last bit.
  assert default.overflow().ncon_max == wide.overflow().ncon_max > 0
  assert torch.equal(default.qpos, wide.qpos) and torch.equal(default.qvel, wide.qvel)


@pytest.mark.parametrize(("multiccd", "ncon", "ncon_peak"), [(True, 43, 46), (False, 25, 26)])
def test_multiccd_reaches_both_backends(multiccd, ncon, ncon_peak):
  model = mixed_lib.world_models(mixed_lib.build_mixed(("wineglass",), np.zeros(1, dtype=int)), multiccd=multiccd)[0]
  assert bool(model.opt.disableflags & mujoco.mjtDisableBit.mjDSBL_MULTICCD) is not multiccd
  task = scene.load_task("wineglass-drink2")
  d = mujoco.MjData(model)
  d.qpos[:] = task.qpos_init
  counts = []
  for _ in range(10):
    mujoco.mj_step(model, d)
    counts.append((d.ncon, d.nefc))
  # Plain MuJoCo C: the glass's pieces resting on the table give several contacts a pair only with multiccd.
  # The first physics step from the pre-grasp has the most; the backends report that peak, not the last step's.
  assert counts[-1][0] == ncon and max(c for c, _ in counts) == counts[0][0] == ncon_peak
  measured = _wineglass_physics(PhysicsCfg(backend="mujoco", multiccd=multiccd))[0].overflow()
  assert (measured.ncon_max, measured.nefc_max) == (ncon_peak, max(r for _, r in counts))
  # MuJoCo Warp in float32 may see a contact at the margin come or go.
  assert abs(_wineglass_physics(PhysicsCfg(backend="warp", multiccd=multiccd))[0].overflow().ncon_max - ncon_peak) <= 1


@pytest.mark.parametrize("block_dim", [0, 48, 512])
def test_unknown_ccd_block_dim_names_the_accepted_ones(block_dim):
  with pytest.raises(MyoDexError, match=rf"ccd_block_dim is {block_dim}; accepted: 32, 64, .*, 256, or None"):
    _wineglass_physics(PhysicsCfg(backend="warp", ccd_block_dim=block_dim))


# Determinism on the CPU ---------------------------------------------------------------------------------------


def _seeded_rewards(backend: str, steps: int) -> torch.Tensor:
  env = MyoDexEnv(EnvCfg(tasks=TASKS, num_envs=NUM_ENVS, seed=3, physics=PhysicsCfg(backend=backend, nthread=2)))
  generator = torch.Generator().manual_seed(3)
  return torch.stack([env.step(torch.rand(NUM_ENVS, NU, generator=generator) * 2.0 - 1.0).reward for _ in range(steps)])


@pytest.mark.parametrize(("backend", "steps"), [("mujoco", 100), ("warp", 25)])
def test_same_seed_same_rewards_bit_for_bit(backend, steps, tmp_path, monkeypatch):
  monkeypatch.chdir(tmp_path)  # MuJoCo writes its instability warnings to MUJOCO_LOG.TXT in the working directory.
  first, second = _seeded_rewards(backend, steps), _seeded_rewards(backend, steps)
  assert first.shape == (steps, NUM_ENVS) and torch.isfinite(first).all()
  assert torch.equal(first, second)


def _two_object_state(mixed) -> tuple[torch.Tensor, torch.Tensor]:
  """The pre-grasps (nworld, nq) of an airplane-and-wineglass batch and seeded controls (2, nworld, nu)."""
  qpos_init = {o: torch.tensor(scene.load_task(t).qpos_init) for o, t in (("airplane", "airplane-fly1"), ("wineglass", "wineglass-drink2"))}
  qpos = torch.stack([qpos_init[mixed.objects[o]] for o in mixed.world_object])
  ctrl = torch.tensor(np.random.default_rng(0).uniform(0.0, 1.0, (2, mixed.nworld, mixed.model.nu)))
  return qpos, ctrl


def _stepped(physics, qpos: torch.Tensor, ctrl: torch.Tensor):
  physics.set_state(torch.ones(len(qpos), dtype=torch.bool), qpos, torch.zeros(len(qpos), physics.qvel.shape[1]))
  for step_ctrl in ctrl:
    physics.ctrl.copy_(step_ctrl)
    physics.step()
  return physics


def _contacts_per_world(physics: WarpPhysics, qpos: torch.Tensor) -> np.ndarray:
  """(nworld,) contacts of each world at qpos (nworld, nq), MuJoCo Warp's collision alone."""
  physics.set_state(torch.ones(len(qpos), dtype=torch.bool), qpos, torch.zeros(len(qpos), physics.qvel.shape[1]))
  mujoco_warp.collision(physics.m, physics.d)
  n = int(physics.d.nacon.numpy()[0])
  return np.bincount(physics.d.contact.worldid.numpy()[:n], minlength=physics.nworld)


def test_multiccd_objects_step_as_a_group_of_their_own():
  mixed = mixed_lib.build_mixed(("airplane", "wineglass"), np.array([0, 1, 0, 1, 0]))
  qpos, ctrl = _two_object_state(mixed)
  grouped = make_physics(mixed, "cpu", PhysicsCfg(backend="warp", multiccd=False, multiccd_objects=("wineglass",)))
  one, several = (WarpPhysics(mixed, "cpu", PhysicsCfg(backend="warp", multiccd=m)) for m in (False, True))
  airplane, wineglass = np.flatnonzero(mixed.world_object == 0), np.flatnonzero(mixed.world_object == 1)
  assert [g.nworld for g in grouped.groups] == [3, 2]
  # The pre-grasps' contacts, one a pair or several: airplane 11 or 13, wineglass 26 or 46.
  counts = {name: _contacts_per_world(p, qpos) for name, p in (("one", one), ("several", several))}
  np.testing.assert_array_equal(counts["one"], [11, 26, 11, 26, 11])
  np.testing.assert_array_equal(counts["several"], [13, 46, 13, 46, 13])
  np.testing.assert_array_equal(_contacts_per_world(grouped.groups[0], qpos[airplane]), counts["one"][airplane])
  np.testing.assert_array_equal(_contacts_per_world(grouped.groups[1], qpos[wineglass]), counts["several"][wineglass])
  # Stepped, each world's rows are its group's. MuJoCo Warp's solver iterates a batch until its slowest world
  # converges, so a world's float32 trajectory also depends on the worlds beside it: only the rows are exact.
  _stepped(grouped, qpos, ctrl)
  for name in ("qpos", "qvel", "act", "actuator_force", "xipos", "ximat", "ten_length", "time"):
    assert torch.equal(getattr(grouped, name)[airplane], getattr(grouped.groups[0], name)), name
    assert torch.equal(getattr(grouped, name)[wineglass], getattr(grouped.groups[1], name)), name
  torch.testing.assert_close(grouped.qpos[airplane], _stepped(one, qpos, ctrl).qpos[airplane], rtol=0, atol=2e-2)
  assert torch.isfinite(grouped.qpos).all() and grouped.overflow().ncon_max > 0


def test_one_world_of_an_object_keeps_its_own_geoms_in_a_group():
  # A group of one world: MuJoCo Warp drops absent meshes only where geom_dataid has more than one row, so
  # without the second row the airplane's pieces would collide in the wineglass's world.
  mixed = mixed_lib.build_mixed(("airplane", "wineglass"), np.array([0, 1, 0]))
  qpos, _ = _two_object_state(mixed)
  grouped = make_physics(mixed, "cpu", PhysicsCfg(backend="warp", multiccd=False, multiccd_objects=("wineglass",)))
  assert grouped.groups[1].m.geom_dataid.shape[0] == 2
  np.testing.assert_array_equal(_contacts_per_world(grouped.groups[1], qpos[1:2]), [46])


@pytest.mark.parametrize(("objects", "multiccd"), [(("airplane",), False), (("wineglass",), True)])
def test_a_batch_of_one_contact_model_steps_as_one_warp_physics(objects, multiccd):
  # Tasks without the named objects (a fine-tuning split, say) or with them alone need no groups; only worlds
  # with several contacts per pair get multiccd_njmax's rows.
  mixed = mixed_lib.build_mixed(objects, np.zeros(2, dtype=int))
  cfg = PhysicsCfg(backend="warp", njmax=480, multiccd=False, multiccd_objects=("wineglass",), multiccd_njmax=960)
  physics = make_physics(mixed, "cpu", cfg)
  assert isinstance(physics, WarpPhysics) and physics.cfg.multiccd is multiccd and physics.cfg.multiccd_objects == ()
  off = bool(physics.model_host.opt.disableflags & mujoco.mjtDisableBit.mjDSBL_MULTICCD)
  assert off is not multiccd
  assert physics.d.njmax == (960 if multiccd else 480) and physics.cfg.multiccd_njmax is None


def test_with_multiccd_on_every_world_has_several_contacts_and_multiccd_njmax_rows():
  # Turning multiccd on over a config that names objects (the gpu preset's) gives every object several contacts.
  mixed = mixed_lib.build_mixed(("airplane", "wineglass"), np.array([0, 1]))
  cfg = PhysicsCfg(backend="warp", njmax=480, multiccd=True, multiccd_objects=("wineglass",), multiccd_njmax=960)
  physics = make_physics(mixed, "cpu", cfg)
  assert isinstance(physics, WarpPhysics) and physics.d.njmax == 960 and physics.njmax_option == "multiccd_njmax"
  assert not physics.model_host.opt.disableflags & mujoco.mjtDisableBit.mjDSBL_MULTICCD
  models = MujocoPhysics(mixed, "cpu", dataclasses.replace(cfg, backend="mujoco", nthread=1))._models
  assert not any(m.opt.disableflags & mujoco.mjtDisableBit.mjDSBL_MULTICCD for m in models)


def test_the_worlds_of_every_multiccd_object_step_in_one_group(monkeypatch):
  # Several named objects share the group of several contacts per pair; the rest keep one. The groups are
  # read from the arguments that GroupedPhysics would get, so no model is compiled.
  mixed = mixed_lib.build_mixed(("airplane", "scissors", "wineglass"), np.array([0, 1, 2, 0, 2, 1]))
  monkeypatch.setattr(physics_lib, "GroupedPhysics", lambda mixed, device, groups: groups)
  cfg = PhysicsCfg(backend="warp", ccd_iterations=16, njmax=480, multiccd=False, multiccd_objects=("wineglass", "scissors"))
  for multiccd_njmax, rows in ((None, 480), (960, 960)):
    groups = make_physics(mixed, "cpu", dataclasses.replace(cfg, multiccd_njmax=multiccd_njmax))
    assert list(groups) == ["one_contact", "multiccd_objects"]
    (one_worlds, one, one_kwargs), (several_worlds, several, several_kwargs) = groups.values()
    assert one_worlds.tolist() == [0, 3] and several_worlds.tolist() == [1, 2, 4, 5]
    assert (one.multiccd, several.multiccd) == (False, True) and one.multiccd_objects == several.multiccd_objects == ()
    assert one.ccd_iterations == several.ccd_iterations == 16
    # Only the several-contact worlds get multiccd_njmax's rows, and their overflow messages name that option.
    assert (one.njmax, several.njmax) == (480, rows) and one.multiccd_njmax is several.multiccd_njmax is None
    assert one_kwargs == {"label": "with one contact per pair"}
    assert several_kwargs == {"label": "of wineglass, scissors", "njmax_option": "multiccd_njmax" if multiccd_njmax else "njmax"}


def test_each_group_keeps_the_whole_batchs_contact_buffer():
  # At the pre-grasps the broadphase pairs a world are airplane 33, wineglass 39: 177 in all. With 36 slots a
  # world, one batch's 180 hold them, while the wineglass's two worlds alone have 72 for their 78.
  mixed = mixed_lib.build_mixed(("airplane", "wineglass"), np.array([0, 1, 0, 1, 0]))
  qpos, ctrl = _two_object_state(mixed)
  wineglass = np.flatnonzero(mixed.world_object == 1)
  cfg = PhysicsCfg(backend="warp", nconmax=36, multiccd=False, multiccd_objects=("wineglass",))
  several = dataclasses.replace(cfg, multiccd=True, multiccd_objects=())
  assert not _stepped(WarpPhysics(mixed, "cpu", several), qpos, ctrl[:1]).overflow().overflowed
  alone = _stepped(WarpPhysics(mixed_lib.world_subset(mixed, wineglass), "cpu", several), qpos[wineglass], ctrl[:1, wineglass])
  with pytest.warns(UserWarning, match="BROADPHASE"):
    assert alone.overflow().overflowed
  grouped = make_physics(mixed, "cpu", cfg)
  assert [g.d.naconmax for g in grouped.groups] == [180, 180]
  np.testing.assert_array_equal(_contacts_per_world(grouped.groups[1], qpos[wineglass]), [46, 46])
  assert int(grouped.groups[1].d.ncollision.numpy()[0]) == 78
  assert not _stepped(grouped, qpos, ctrl[:1]).overflow().overflowed


def test_mujoco_c_sets_multiccd_per_object():
  mixed = mixed_lib.build_mixed(("airplane", "wineglass"), np.array([0, 1]))
  models = mixed_lib.world_models(mixed, multiccd=False, multiccd_objects=("wineglass",))
  off = [bool(m.opt.disableflags & mujoco.mjtDisableBit.mjDSBL_MULTICCD) for m in models]
  assert off == [True, False]
  qpos, ctrl = _two_object_state(mixed)
  cfg = PhysicsCfg(backend="mujoco", nthread=1, multiccd=False, multiccd_objects=("wineglass",))
  per_object = _stepped(make_physics(mixed, "cpu", cfg), qpos, ctrl)
  for multiccd, world in ((False, 0), (True, 1)):
    reference = _stepped(make_physics(mixed, "cpu", PhysicsCfg(backend="mujoco", nthread=1, multiccd=multiccd)), qpos, ctrl)
    assert torch.equal(per_object.qpos[world], reference.qpos[world])


@pytest.mark.parametrize(
  ("cfg", "message"),
  [
    (PhysicsCfg(multiccd=False, multiccd_objects=("wineglas",)), r"unknown objects \['wineglas'\]; accepted: airplane, .*wineglass"),
    (PhysicsCfg(multiccd=False, multiccd_objects=("wineglass",), multiccd_njmax=0), r"multiccd_njmax is 0; give at least 1"),
    (PhysicsCfg(multiccd=False, multiccd_njmax=960), r"multiccd_njmax is 960, but with multiccd off no multiccd_objects name"),
  ],
)
def test_bad_multiccd_objects_are_named(cfg, message):
  mixed = mixed_lib.build_mixed(("airplane", "wineglass"), np.array([0, 1]))
  for backend in ("warp", "mujoco"):
    with pytest.raises(MyoDexError, match=message):
      make_physics(mixed, "cpu", dataclasses.replace(cfg, backend=backend))


def test_one_warp_physics_refuses_two_contact_models():
  mixed = mixed_lib.build_mixed(("airplane", "wineglass"), np.array([0, 1]))
  with pytest.raises(MyoDexError, match=r"cannot take multiccd_objects \['wineglass'\] or multiccd_njmax None; build the physics with make_physics"):
    WarpPhysics(mixed, "cpu", PhysicsCfg(backend="warp", multiccd=False, multiccd_objects=("wineglass",)))
