"""`myodex parity` on the MuJoCo C backend: one episode per task, short episodes, the tiny prior's checkpoint."""

import json

import pytest
from tiny_runs import TASKS

from myodex_warp import cli
from myodex_warp.bench.parity import METRICS, ParityArgs, default_out, main, summarise, task_cell
from myodex_warp.errors import MyoDexError
from myodex_warp.sim.physics import MujocoPhysics, Overflow

EPISODE_LENGTH = 6
SEEDS = (0, 1, 2)


@pytest.fixture(scope="module")
def same_setting(prior, tmp_path_factory):
  """A parity check of ccd_iterations 35 against itself, and the path of its JSON document."""
  out = tmp_path_factory.mktemp("parity") / "same.json"
  args = ParityArgs(
    checkpoint=str(prior.checkpoint),
    baseline_ccd_iterations=35,
    ccd_iterations=35,
    episodes=1,
    seeds=SEEDS,
    episode_length=EPISODE_LENGTH,
    out=str(out),
  )
  return main(args), out


def test_same_setting_has_zero_difference_and_parity(same_setting):
  doc, _ = same_setting
  # MuJoCo C steps the same policy from the same seeds bit for bit alike, so nothing may differ at all.
  for key in METRICS:
    row = doc["metrics"][key]
    assert row["diff"] == 0.0 and row["baseline"] == row["candidate"] and row["within_noise"]
  assert all(row["diff"] == 0.0 for rows in doc["task_metrics"].values() for row in rows.values())
  baseline, candidate = (doc["settings"][s]["runs"] for s in ("baseline", "candidate"))
  assert [run["tasks"] for run in baseline] == [run["tasks"] for run in candidate]
  assert doc["overflowed"] == {"baseline": False, "candidate": False} and doc["parity"] is True


def test_an_overflow_under_a_setting_makes_the_verdict_no(prior, tmp_path, monkeypatch, capsys):
  # Both settings step the same physics here, so every metric is within noise: only the overflow says no.
  full = Overflow(overflowed=True, messages=["MuJoCo C's arena filled"])
  monkeypatch.setattr(MujocoPhysics, "overflow", lambda self: full)
  args = ParityArgs(checkpoint=str(prior.checkpoint), episodes=1, seeds=(0, 1), episode_length=3, out=str(tmp_path / "p.json"))
  doc = main(args)
  assert all(doc["metrics"][key]["within_noise"] for key in METRICS)
  assert doc["overflowed"] == {"baseline": True, "candidate": True} and doc["parity"] is False
  assert all(run["overflowed"] for setting in doc["settings"].values() for run in setting["runs"])
  printed = capsys.readouterr().out
  assert "physics buffers overflowed under the baseline and the candidate" in printed and "parity: NO" in printed


def _run(tasks: dict[str, tuple[float, float, float]]) -> dict:
  """One run's record from per-task (success, error, orientation), with the mean over tasks as `parity` makes it."""
  rows = {name: dict(zip(METRICS, values)) for name, values in tasks.items()}
  return {"tasks": rows, "mean": {key: sum(row[key] for row in rows.values()) / len(rows) for key in METRICS}}


def test_task_metrics_compare_each_metric_of_each_task_over_seeds():
  # Two seeds a setting. Task a's success: baseline 0.0, 0.2 and candidate 0.1, 0.5, so diff = 0.3 - 0.1 = 0.2
  # and se = sqrt(0.02 / 2 + 0.08 / 2) = sqrt(0.05). Task b's error: baseline 0.10, 0.10 and candidate 0.11,
  # 0.13, so diff = 0.02 and se = sqrt(0 + 0.0002 / 2) = 0.01.
  runs = {
    "baseline": [_run({"a": (0.0, 0.5, 1.0), "b": (0.0, 0.10, 2.0)}), _run({"a": (0.2, 0.5, 1.0), "b": (0.0, 0.10, 2.0)})],
    "candidate": [_run({"a": (0.1, 0.5, 1.0), "b": (0.0, 0.11, 2.0)}), _run({"a": (0.5, 0.5, 1.0), "b": (0.0, 0.13, 2.0)})],
  }
  metrics, tasks = summarise(runs, ("a", "b"))
  a, b = tasks["success"]["a"], tasks["error"]["b"]
  assert a["baseline"] == pytest.approx(0.1) and a["candidate"] == pytest.approx(0.3)
  assert a["diff"] == pytest.approx(0.2) and a["se"] == pytest.approx(0.05**0.5) and a["within_noise"]
  assert b["diff"] == pytest.approx(0.02) and b["se"] == pytest.approx(0.01)
  assert tasks["success"]["b"] == {"baseline": 0.0, "candidate": 0.0, "diff": 0.0, "se": 0.0, "within_noise": True}
  # The means over the two tasks: success 0.05, 0.15 against 0.05, 0.25.
  assert metrics["success"]["diff"] == pytest.approx(0.1) and metrics["error"]["diff"] == pytest.approx(0.01)
  assert task_cell(b, 1e3, 2) == "+20.00 (10.00) "
  assert task_cell({**b, "diff": 0.03, "within_noise": False}, 1e3, 2) == "+30.00 (10.00)*"


def test_seeds_give_different_metrics(same_setting):
  _, out = same_setting
  doc = json.loads(out.read_text())
  runs = doc["settings"]["baseline"]["runs"]
  assert [run["seed"] for run in runs] == list(SEEDS)
  # The sampled actions differ from seed to seed, so the noise estimate is not trivially zero.
  assert len({run["mean"]["error"] for run in runs}) == len(SEEDS)
  assert doc["metrics"]["error"]["se"] > 0.0


def test_document_keys(same_setting):
  _, out = same_setting
  doc = json.loads(out.read_text())
  assert set(doc) == {
    "format", "checkpoint", "tasks", "episodes", "episode_length", "seeds", "device", "backend", "settings", "metrics",
    "task_metrics", "overflowed", "parity",
  }  # fmt: skip
  assert doc["format"] == "myodex-parity/2" and doc["backend"] == "mujoco" and doc["tasks"] == list(TASKS)
  assert doc["episodes"] == 1 and doc["episode_length"] == EPISODE_LENGTH and doc["seeds"] == list(SEEDS)
  assert set(doc["settings"]) == {"baseline", "candidate"}
  for setting in doc["settings"].values():
    assert set(setting) == {"ccd_iterations", "multiccd", "multiccd_objects", "njmax", "seconds", "runs"} and setting["seconds"] > 0
    assert setting["ccd_iterations"] == 35 and setting["multiccd"] is True and setting["multiccd_objects"] == []
    # The prior's run kept PhysicsCfg's 600 rows a world.
    assert setting["njmax"] == 600
    for run in setting["runs"]:
      assert set(run) == {"seed", "seconds", "overflowed", "buffers", "tasks", "mean"} and set(run["mean"]) == set(METRICS)
      assert run["overflowed"] is False
      # The hand rests against joint limits, so its worlds have constraint rows, within the buffer.
      assert set(run["buffers"]) == {"ncon_max", "nefc_max", "ncollision_max"} and 0 < run["buffers"]["nefc_max"] <= 600
      assert set(run["tasks"]) == set(TASKS)
      assert all(set(row) == {*METRICS, "episodes"} and row["episodes"] >= 1 for row in run["tasks"].values())
  assert set(doc["metrics"]) == set(doc["task_metrics"]) == set(METRICS)
  assert all(list(rows) == list(TASKS) for rows in doc["task_metrics"].values())
  for row in [*doc["metrics"].values(), *(row for rows in doc["task_metrics"].values() for row in rows.values())]:
    assert set(row) == {"baseline", "candidate", "diff", "se", "within_noise"}


@pytest.mark.parametrize(("multiccd_njmax", "rows"), [(None, 480), (960, 960), (300, 480)])
def test_both_settings_size_every_worlds_rows_as_the_runs_largest(multiccd_njmax, rows):
  from myodex_warp.bench.parity import ParityArgs, physics_overrides
  from myodex_warp.sim.physics import PhysicsCfg

  args = ParityArgs(checkpoint="c.pt", ccd_iterations=16, multiccd=False, multiccd_objects=("wineglass",))
  trained = PhysicsCfg(njmax=480, multiccd=False, multiccd_objects=("scissors",), multiccd_njmax=multiccd_njmax)
  overrides = physics_overrides(args, trained)
  assert overrides["baseline"] == {"ccd_iterations": None, "multiccd": True, "multiccd_objects": (), "njmax": rows, "multiccd_njmax": None}
  assert overrides["candidate"] == {
    "ccd_iterations": 16, "multiccd": False, "multiccd_objects": ("wineglass",), "njmax": rows, "multiccd_njmax": None,
  }  # fmt: skip


def test_command_line_compares_the_model_default_with_a_candidate(prior, tmp_path, capsys):
  out = tmp_path / "ccd10.json"
  argv = ["parity", "--checkpoint", str(prior.checkpoint), "--ccd-iterations", "10", "--no-multiccd", "--episodes", "1"]
  argv += ["--multiccd-objects", "wineglass"]
  assert cli.main([*argv, "--seeds", "0", "1", "--episode-length", "3", "--out", str(out)]) == 0
  doc = json.loads(out.read_text())
  assert doc["settings"]["baseline"]["ccd_iterations"] == 35 and doc["settings"]["candidate"]["ccd_iterations"] == 10
  assert doc["settings"]["baseline"]["multiccd"] is True and doc["settings"]["candidate"]["multiccd"] is False
  assert doc["settings"]["baseline"]["multiccd_objects"] == [] and doc["settings"]["candidate"]["multiccd_objects"] == ["wineglass"]
  assert doc["parity"] == all(doc["metrics"][key]["within_noise"] for key in METRICS)
  printed = capsys.readouterr().out
  assert "ccd_iterations 35, several contacts per pair (baseline) against ccd_iterations 10, one contact per pair (several for wineglass)" in printed
  assert "parity:" in printed
  assert "per task, diff (se), * beyond 2 se" in printed and all(f"  {name} " in printed for name in TASKS)


@pytest.mark.parametrize(
  "change, name",
  [({"ccd_iterations": 12}, "parity_ccd12.json"), ({"ccd_iterations": 12, "multiccd": False}, "parity_ccd12_nomulticcd.json"),
   ({"multiccd": False}, "parity_nomulticcd.json"), ({}, "parity_default.json"),
   ({"multiccd": False, "multiccd_objects": ("wineglass",)}, "parity_nomulticcd_multiccd-wineglass.json")],
)  # fmt: skip
def test_default_out_names_the_candidate(tmp_path, change, name):
  assert default_out(ParityArgs(checkpoint=str(tmp_path / "latest.pt"), **change)) == tmp_path / name


@pytest.mark.parametrize(
  "change, message",
  [
    ({"seeds": (0,)}, r"seeds \[0\] give no seed-to-seed noise; give at least 2"),
    ({"seeds": (1, 1)}, r"seeds \[1, 1\] repeat a seed"),
    ({"ccd_iterations": 0}, r"ccd_iterations is 0; give at least 1, or leave it unset for the model's own \(35\)"),
    ({"baseline_ccd_iterations": -1}, "baseline_ccd_iterations is -1; give at least 1"),
    ({"episodes": 0}, "episodes is 0; run at least 1 episode per task"),
    ({"episode_length": 0}, "episode_length is 0"),
  ],
)
def test_bad_arguments_raise(tmp_path, change, message):
  args = ParityArgs(**{"checkpoint": str(tmp_path / "missing.pt"), "ccd_iterations": 10, "out": str(tmp_path / "p.json"), **change})
  with pytest.raises(MyoDexError, match=message):
    main(args)
  assert not (tmp_path / "p.json").exists()


def test_missing_checkpoint_raises(tmp_path):
  with pytest.raises(MyoDexError, match="does not exist"):
    main(ParityArgs(checkpoint=str(tmp_path / "missing.pt"), ccd_iterations=10))
