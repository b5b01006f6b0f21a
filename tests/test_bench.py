"""The benchmark commands on the CPU: `myodex bench --device cpu` at a tiny size writes the documented JSON;
`profile-train`, `buffers` and `run-stats` give the numbers they are checked against."""

import json
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def test_bench_cpu_writes_documented_json(tmp_path):
  out = tmp_path / "bench.json"
  cmd = [sys.executable, "-m", "myodex_warp", "bench", "--device", "cpu", "--sizes", "2", "--task-sets", "cup-drink1",
         "--backends", "mujoco", "warp", "--steps", "2", "--warmup", "1", "--train-iterations", "1", "--out", str(out)]
  run = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
  assert run.returncode == 0, run.stderr[-2000:]
  doc = json.loads(out.read_text())
  assert {"python", "torch", "mujoco", "warp", "cpu_count", "date"} <= set(doc["machine"])
  rows = {r["backend"]: r for r in doc["rows"]}
  assert set(rows) == {"mujoco", "warp", "train", "rollout"}
  for row in rows.values():
    assert row["tasks"] == "cup-drink1" and row["nworld"] == 2 and row["env_steps_per_s"] > 0
  assert rows["warp"]["raw_steps_per_s"] > 0 and rows["mujoco"]["raw_steps_per_s"] > 0 and rows["warp"]["overflow"] == []
  train = rows["train"]
  assert train["iterations"] == 1 and train["collect_steps_per_s"] > train["env_steps_per_s"] and train["update_s_per_iteration"] > 0
  assert rows["warp"]["env_over_raw"] == rows["warp"]["env_steps_per_s"] / rows["warp"]["raw_steps_per_s"]


def _profile_args(tmp_path, **kwargs):
  from myodex_warp.bench.train_profile import TrainProfileArgs
  from myodex_warp.training.config import gpu_preset

  train = gpu_preset(("cup-drink1",))
  train.device = "cpu"
  train.env.num_envs = 2
  train.runner.num_steps_per_env = 3
  train.runner.max_samples = 60
  return TrainProfileArgs(train=train, out=str(tmp_path / "profile.json"), **kwargs)


def test_profile_train_phases_add_up(tmp_path):
  from myodex_warp.bench.train_profile import PHASES, main

  doc = main(_profile_args(tmp_path, iterations=2, random_steps=2, update_precisions=("fp32", "bf16"), update_repeats=1,
                           kernel_profile_steps=2))
  assert json.loads((tmp_path / "profile.json").read_text())["samples_per_iteration"] == doc["samples_per_iteration"] == 6
  assert len(doc["iterations"]) == 3
  for it in doc["iterations"]:
    assert all(it[p] > 0 for p in PHASES)
    assert it["physics"] < it["env"]
    # The phases partition the iteration: collection (its five parts) and update, up to the loop's own calls.
    parts = it["act"] + it["env"] + it["process"] + it["returns"] + it["other"] + it["update"]
    assert abs(parts - it["wall_s"]) < 0.05 * it["wall_s"]
  mean = doc["mean"]
  assert abs(mean["wall_s"] - (doc["iterations"][1]["wall_s"] + doc["iterations"][2]["wall_s"]) / 2) < 1e-9
  assert doc["samples_per_s"] == 6 / mean["wall_s"]
  assert doc["collect_env_steps_per_s"] == 6 / mean["env"]
  # 60 samples are 10 iterations of 6: startup, the warm-up and 9 more at the mean.
  assert doc["budget_samples"] == 60
  expected = doc["startup_s"] + doc["iterations"][0]["wall_s"] + 9 * mean["wall_s"]
  assert abs(doc["estimated_budget_s"] - expected) < 1e-9
  assert doc["random_env_steps_per_s"] > 0 and 0 < doc["random_physics_share"] < 1
  # The hand rests against its joint limits, so the busiest world has constraint rows, within the buffer.
  assert 0 < doc["nefc_max"] <= doc["args"]["train"]["env"]["physics"]["njmax"] and doc["ncon_max"] >= 0
  assert set(doc["update_s"]) == {"fp32", "bf16"} and all(len(v) == 1 and v[0] > 0 for v in doc["update_s"].values())
  # On the CPU the profile lists torch's operations of the two steps, the env's quaternion products among them.
  table = (tmp_path / "profile_kernels.txt").read_text()
  assert doc["kernel_profile"] == str(tmp_path / "profile_kernels.txt") and "Self CPU" in table and "aten::" in table


def test_profile_train_rejects_unknown_precision(tmp_path):
  import pytest

  from myodex_warp.bench.train_profile import main
  from myodex_warp.errors import MyoDexError

  with pytest.raises(MyoDexError, match="'fp16'; accepted: bf16, fp32, tf32"):
    main(_profile_args(tmp_path, update_precisions=("fp16",)))


def test_ppo_update_bench_writes_timings(tmp_path):
  out = tmp_path / "ppo.json"
  cmd = [sys.executable, "scripts/ppo_update_bench.py", "16", "--out", str(out)]
  run = subprocess.run(cmd, capture_output=True, text=True, timeout=600, cwd=ROOT)
  assert run.returncode == 0, run.stderr[-2000:]
  (row,) = json.loads(out.read_text())["rows"]
  # gpu preset: 24 steps per world; three timings of the collection calls, three of each update precision.
  assert (row["num_envs"], row["samples"]) == (16, 16 * 24)
  assert len(row["rollout_s"]) == 3 and all(t > 0 for t in row["rollout_s"])
  assert set(row["update_s"]) == {"fp32", "tf32", "bf16"} and all(len(v) == 3 and min(v) > 0 for v in row["update_s"].values())


def test_buffers_counts_each_reference_grasp_against_the_gpu_preset(tmp_path, capsys):
  import copy

  import mujoco

  from myodex_warp import cli
  from myodex_warp.sim.mixed import set_options
  from myodex_warp.sim.scene import load_task
  from myodex_warp.tasks.reference import NROBOT, quat2euler

  out = tmp_path / "buffers.json"
  assert cli.main(["buffers", "--tasks", "cup-drink1", "wineglass-toast1", "teapot-pour2", "--json", str(out)]) == 0
  rows = {r["task"]: r for r in json.loads(out.read_text())["tasks"]}
  # MuJoCo C's counts at the reference frames, ccd_iterations 16: several contacts per pair, then one.
  expected = {"cup-drink1": (492, 91, 403, 75), "wineglass-toast1": (614, 124, 475, 97), "teapot-pour2": (799, 143, 555, 98)}
  for task, (rows_several, ncon_several, rows_one, ncon_one) in expected.items():
    assert (rows[task]["several"]["nefc_max"], rows[task]["several"]["ncon_max"]) == (rows_several, ncon_several)
    assert (rows[task]["one"]["nefc_max"], rows[task]["one"]["ncon_max"]) == (rows_one, ncon_one)
  # The frame of the most rows, posed by hand from the reference's arrays, gives those rows again.
  scene = load_task("teapot-pour2")
  model = copy.copy(scene.model)
  set_options(model, 16, multiccd=False)
  k = rows["teapot-pour2"]["one"]["frame"]
  data = mujoco.MjData(model)
  data.qpos[:] = scene.qpos_init
  data.qpos[:NROBOT] = scene.reference.robot[k]
  data.qpos[NROBOT : NROBOT + 3] = scene.reference.object[k, :3]
  data.qpos[NROBOT + 3 : NROBOT + 6] = quat2euler(scene.reference.object[k, 3:])
  mujoco.mj_forward(model, data)
  assert data.nefc == 555
  # The gpu preset: one contact a pair and 480 rows for the cup and the teapot, several and 960 for the wineglass.
  preset = {task: row["preset"] for task, row in rows.items()}
  assert preset["cup-drink1"] == {"contacts_per_pair": "one", "nefc_max": 403, "njmax": 480, "fits": True, "ncon_max": 75, "nconmax": 64}
  assert preset["wineglass-toast1"] == {
    "contacts_per_pair": "several", "nefc_max": 614, "njmax": 960, "fits": True, "ncon_max": 124, "nconmax": 64,
  }  # fmt: skip
  assert preset["teapot-pour2"] == {"contacts_per_pair": "one", "nefc_max": 555, "njmax": 480, "fits": False, "ncon_max": 98, "nconmax": 64}
  table = capsys.readouterr().out
  assert "555 / 480, 98 / 64 (one)  needs more rows" in table and "614 / 960, 124 / 64 (several)\n" in table
  # (75 + 124 + 98) / 3 contacts a world in one batch of the three.
  assert "in equal shares: 99.0 contacts a world under the gpu preset, of its 64 slots a world" in table


def test_buffers_refuses_a_bad_ccd_iterations(capsys):
  from myodex_warp import cli

  assert cli.main(["buffers", "--tasks", "cup-drink1", "--ccd-iterations", "0"]) == 2
  assert "ccd_iterations is 0; give at least 1" in capsys.readouterr().err


def test_gpu_bench_presets_flags_are_the_gpu_presets_physics():
  # scripts/gpu_bench.sh writes the preset's physics out as `myodex bench` flags; they must not drift from it.
  import shlex

  import tyro

  from myodex_warp.bench.run import BenchArgs, _physics_cfg
  from myodex_warp.training.config import gpu_preset

  line = next(line for line in (ROOT / "scripts" / "gpu_bench.sh").read_text().splitlines() if line.startswith("PRESET="))
  args = tyro.cli(BenchArgs, args=shlex.split(line.split("=", 1)[1].strip('"')))
  bench, preset = _physics_cfg("auto", args), gpu_preset().env.physics
  for name in ("ccd_iterations", "njmax", "multiccd", "multiccd_objects", "multiccd_njmax"):
    assert getattr(bench, name) == getattr(preset, name), name


def _write_run(run_dir: Path, cfg, records: list[dict]) -> None:
  import dataclasses

  run_dir.mkdir()
  (run_dir / "config.json").write_text(json.dumps(dataclasses.asdict(cfg)))
  (run_dir / "metrics.jsonl").write_text("".join(json.dumps(r) + "\n" for r in records))
  resumes = [{"iteration": 1, "git": "fedcba9876543210", "torch": "2.13.0"}]
  (run_dir / "versions.json").write_text(json.dumps({"git": "0123456789abcdef", "resumes": resumes}))


def test_run_stats_of_a_grouped_run_that_stopped_early(tmp_path, capsys):
  from myodex_warp import cli
  from myodex_warp.training.config import gpu_preset

  # 4 worlds × 5 steps = 20 samples an iteration, and a budget of 60: 3 iterations, of which 2 ran.
  cfg = gpu_preset()
  cfg.env.num_envs, cfg.runner.num_steps_per_env, cfg.runner.max_samples = 4, 5, 60

  def record(iteration, wall_time, collect_s, update_s, one, several, overflowed):
    groups = {
      "one_contact": dict(zip(("nefc_max", "ncon_max", "ncollision_max"), one), overflowed=False),
      "multiccd_objects": dict(zip(("nefc_max", "ncon_max", "ncollision_max"), several), overflowed=overflowed),
    }
    return {
      "iteration": iteration, "samples": 20 * iteration, "wall_time": wall_time, "samples_per_s": 20 / (collect_s + update_s),
      "collect_s": collect_s, "update_s": update_s, "overflowed": overflowed, "buffers": {"groups": groups},
    }  # fmt: skip

  records = [record(1, 2.0, 1.5, 0.5, (30, 70, 200), (500, 40, 90), False), record(2, 6.0, 3.0, 1.0, (40, 60, 100), (990, 50, 80), True)]
  _write_run(tmp_path / "run", cfg, records)
  out = tmp_path / "stats.json"
  assert cli.main(["run-stats", str(tmp_path / "run"), "--json", str(out)]) == 0
  (stats,) = json.loads(out.read_text())["runs"]
  assert (stats["iterations"], stats["total_iterations"], stats["samples"], stats["total_samples"]) == (2, 3, 40, 60)
  assert stats["training_s"] == 6.0 and stats["samples_per_s"] == 40 / 6.0
  assert (stats["first_samples_per_s"], stats["last_samples_per_s"]) == (10.0, 5.0)
  # The one iteration left at the last one's 4 s.
  assert (stats["remaining_s_at_last_pace"], stats["projected_training_s"]) == (4.0, 10.0)
  assert stats["overflowed_iterations"] == [2] and stats["git"] == "0123456789abcdef"
  assert stats["resumes"] == [{"iteration": 1, "git": "fedcba9876543210"}]
  one, several = stats["buffers"]
  # The gpu preset's rows (480 with one contact, 960 with several) and 64 slots a world × 4 worlds per group.
  assert one == {
    "group": "one_contact", "nefc_max": 40, "nefc_iteration": 2, "ncon_max": 70, "ncon_iteration": 1,
    "ncollision_max": 200, "ncollision_iteration": 1, "njmax": 480, "slots": 256, "overflowed_iterations": [],
  }  # fmt: skip
  assert several == {
    "group": "multiccd_objects", "nefc_max": 990, "nefc_iteration": 2, "ncon_max": 50, "ncon_iteration": 2,
    "ncollision_max": 90, "ncollision_iteration": 1, "njmax": 960, "slots": 256, "overflowed_iterations": [2],
  }  # fmt: skip
  text = capsys.readouterr().out
  assert "(git 0123456): 2 of 3 iterations, 40 of 60 samples (4 worlds × 5 steps)" in text
  assert "1 iteration left, at the last one's pace: 4.0 s more, 10.0 s (0.2 min) of training in all" in text
  assert "iterations whose physics buffers overflowed: 2\n" in text and "resumed at iteration 1 (git fedcba9)" in text
  assert "990 of 960 (2)" in text and "200 of 256 (1)" in text


def test_run_stats_of_a_finished_cpu_run(prior, capsys):
  from myodex_warp import cli
  from myodex_warp.bench.run_stats import run_stats
  from myodex_warp.training.runner import read_jsonl

  # The tiny run steps MuJoCo C, whose arena has no fixed rows or slots; its counts are its busiest world's.
  records = read_jsonl(prior.run_dir / "metrics.jsonl")
  stats = run_stats(prior.run_dir)
  assert (stats["iterations"], stats["total_iterations"]) == (2, 2) and stats["remaining_s_at_last_pace"] == 0
  assert stats["training_s"] == records[-1]["wall_time"] > 0
  (peaks,) = stats["buffers"]
  assert peaks["group"] == "all" and (peaks["njmax"], peaks["slots"]) == (None, None)
  assert peaks["nefc_max"] == max(r["buffers"]["nefc_max"] for r in records) > 0
  assert cli.main(["run-stats", str(prior.run_dir)]) == 0
  text = capsys.readouterr().out
  assert "left, at the last one's pace" not in text and f"{peaks['nefc_max']} ({peaks['nefc_iteration']})" in text


@pytest.mark.parametrize(("tasks", "multiccd", "njmax"), [(("cup-drink1",), False, 480), (("wineglass-drink2",), False, 960), (("cup-drink1",), True, 960)])
def test_run_stats_gives_one_models_worlds_the_rows_of_their_contact_model(tmp_path, tasks, multiccd, njmax):
  from myodex_warp.bench.run_stats import run_stats
  from myodex_warp.training.config import gpu_preset

  # Worlds of one contact model step as one model, whose report has no groups: the cup's with one contact per
  # pair get njmax, the wineglass's (a multiccd object) or any with multiccd on get multiccd_njmax.
  cfg = gpu_preset(tasks)
  cfg.env.num_envs, cfg.env.physics.multiccd = 8, multiccd
  record = {
    "iteration": 1, "samples": 8 * 24, "wall_time": 1.0, "samples_per_s": 192.0, "collect_s": 0.9, "update_s": 0.1,
    "overflowed": False, "buffers": {"ncon_max": 12, "nefc_max": 300, "ncollision_max": 40},
  }  # fmt: skip
  _write_run(tmp_path / "run", cfg, [record])
  (peaks,) = run_stats(tmp_path / "run")["buffers"]
  assert (peaks["group"], peaks["nefc_max"], peaks["njmax"], peaks["slots"]) == ("all", 300, njmax, 64 * 8)


def test_run_stats_refuses_a_directory_without_a_run(tmp_path, capsys):
  from myodex_warp import cli

  (tmp_path / "config.json").write_text("{}")
  assert cli.main(["run-stats", str(tmp_path)]) == 2
  assert f"{str(tmp_path)!r} is not a run directory: it lacks metrics.jsonl" in capsys.readouterr().err
  (tmp_path / "metrics.jsonl").write_text("")
  assert cli.main(["run-stats", str(tmp_path)]) == 2
  assert "holds no iteration yet" in capsys.readouterr().err


def test_bench_times_each_task_of_a_mixed_batch_alone(tmp_path, capsys):
  from myodex_warp import cli

  out = tmp_path / "bench.json"
  args = ["bench", "--device", "cpu", "--sizes", "2", "--task-sets", "cup-drink1,airplane-fly1", "--backends", "mujoco",
          "--single-tasks", "--steps", "2", "--warmup", "1", "--no-rollout-baseline", "--out", str(out)]  # fmt: skip
  assert cli.main(args) == 0
  doc = json.loads(out.read_text())
  speed = {r["tasks"]: r for r in doc["rows"]}
  assert list(speed) == ["cup-drink1,airplane-fly1", "cup-drink1", "airplane-fly1"]
  (entry,) = doc["mixed_over_single"]
  assert (entry["tasks"], entry["nworld"], entry["backend"], entry["ntasks"]) == ("cup-drink1,airplane-fly1", 2, "mujoco", 2)
  for key in ("env", "raw"):
    mixed, cup, airplane = (speed[t][f"{key}_steps_per_s"] for t in speed)
    harmonic = 2 / (1 / cup + 1 / airplane)
    assert entry[f"{key}_single_harmonic"] == pytest.approx(harmonic, rel=1e-12)
    assert entry[f"{key}_mixed_over_single"] == pytest.approx(mixed / harmonic, rel=1e-12)
    fastest = "cup-drink1" if cup > airplane else "airplane-fly1"
    assert entry[f"{key}_fastest_single"] == fastest
    assert entry[f"{key}_mixed_over_fastest"] == pytest.approx(mixed / max(cup, airplane), rel=1e-12)
  assert f"mixed over its 2 tasks' own batches (harmonic mean): env {entry['env_mixed_over_single']:.2f}" in capsys.readouterr().out


def test_bench_times_an_overflowing_task_again_with_doubled_buffers(tmp_path, capsys):
  from myodex_warp import cli

  # Warp's CPU device at 10 contacts a world: each pre-grasp alone needs more broadphase slots, airplane 68 of
  # the 80 that two doublings give two worlds, the cup 88.
  out = tmp_path / "bench.json"
  args = ["bench", "--device", "cpu", "--sizes", "2", "--task-sets", "airplane-fly1,cup-drink1", "--backends", "warp",
          "--single-tasks", "--steps", "2", "--warmup", "1", "--no-rollout-baseline", "--nconmax", "10", "--njmax", "100",
          "--out", str(out)]  # fmt: skip
  with pytest.warns(UserWarning, match="MuJoCo Warp buffers overflowed"):
    assert cli.main(args) == 0
  rows = {r["tasks"]: r for r in json.loads(out.read_text())["rows"]}
  assert list(rows) == ["airplane-fly1,cup-drink1", "airplane-fly1", "cup-drink1"]
  mixed, airplane, cup = rows.values()
  assert mixed["buffers"] == {"nconmax": 10, "njmax": 100, "multiccd_njmax": None} and mixed["overflow"]
  assert airplane["buffers"] == {"nconmax": 40, "njmax": 400, "multiccd_njmax": None} and not airplane["overflow"]
  assert cup["buffers"] == airplane["buffers"] and cup["overflow"]
  (entry,) = json.loads(out.read_text())["mixed_over_single"]
  assert entry["overflowed"] == ["airplane-fly1,cup-drink1", "cup-drink1"]
  printed = capsys.readouterr().out
  assert "airplane-fly1: its buffers overflowed; timing it again with nconmax 20, njmax 200, multiccd_njmax None" in printed
  assert "not comparable, these batches overflowed: airplane-fly1,cup-drink1, cup-drink1" in printed
