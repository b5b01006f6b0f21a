"""`myodex parity` on the MuJoCo C backend: one episode per task, short episodes, the tiny prior's checkpoint."""

import json

import pytest
from tiny_runs import TASKS

from myodex_warp import cli
from myodex_warp.bench.parity import METRICS, ParityArgs, default_out, main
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
  assert all(row["diff"] == 0.0 for row in doc["task_success"].values())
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
    "task_success", "overflowed", "parity",
  }  # fmt: skip
  assert doc["format"] == "myodex-parity/1" and doc["backend"] == "mujoco" and doc["tasks"] == list(TASKS)
  assert doc["episodes"] == 1 and doc["episode_length"] == EPISODE_LENGTH and doc["seeds"] == list(SEEDS)
  assert set(doc["settings"]) == {"baseline", "candidate"}
  for setting in doc["settings"].values():
    assert set(setting) == {"ccd_iterations", "multiccd", "multiccd_objects", "seconds", "runs"} and setting["seconds"] > 0
    assert setting["ccd_iterations"] == 35 and setting["multiccd"] is True and setting["multiccd_objects"] == []
    for run in setting["runs"]:
      assert set(run) == {"seed", "seconds", "overflowed", "tasks", "mean"} and set(run["mean"]) == set(METRICS)
      assert run["overflowed"] is False
      assert set(run["tasks"]) == set(TASKS)
      assert all(set(row) == {*METRICS, "episodes"} and row["episodes"] >= 1 for row in run["tasks"].values())
  assert set(doc["metrics"]) == set(METRICS) and set(doc["task_success"]) == set(TASKS)
  for row in [*doc["metrics"].values(), *doc["task_success"].values()]:
    assert set(row) == {"baseline", "candidate", "diff", "se", "within_noise"}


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
