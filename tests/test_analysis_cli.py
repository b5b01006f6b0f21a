"""The analysis commands end to end on a tiny trained checkpoint (CPU): `myodex synergy` recording rollouts,
`myodex eval --noise-mm` sweeps with their plot, and `myodex report --runs`."""

from __future__ import annotations

import json

import numpy as np
import pytest

from myodex_warp import cli
from myodex_warp.analysis import synergy
from myodex_warp.sim.physics import MujocoPhysics
from myodex_warp.training import runner as runner_lib
from myodex_warp.training.evaluate import evaluate
from tiny_runs import TASKS

ROLLOUTS = 2
PER_TASK_KEYS = {"vaf_curve", "vaf", "W", "samples", "rollout_steps"}
RESULT_KEYS = {"n_synergies", "max_synergies", "threshold", "seed", "tasks", "per_task", "shared", "cosine", "mean_shared", "std_shared"}


def _png_ok(path) -> bool:
  return path.is_file() and path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_synergy_records_checkpoint_and_random_policy(prior, tmp_path):
  out = tmp_path / "synergy"
  argv = ["synergy", "--checkpoint", str(prior.checkpoint), "--policy", "random", "--tasks", *TASKS]
  assert cli.main(argv + ["--rollouts", str(ROLLOUTS), "--out", str(out)]) == 0
  saved = json.loads((out / "synergy.json").read_text())
  label = f"{prior.checkpoint.parent.name}/{prior.checkpoint.stem}"
  assert saved["format"] == synergy.SYNERGY_FORMAT and list(saved["results"]) == [label, "random"]
  for result in saved["results"].values():
    assert set(result) == RESULT_KEYS and result["tasks"] == list(TASKS)
    assert (result["n_synergies"], result["max_synergies"], result["threshold"]) == (12, 20, 0.8)
    assert np.array(result["shared"]).shape == (2, 2) and result["mean_shared"] is not None
    for entry in result["per_task"].values():
      assert set(entry) == PER_TASK_KEYS and np.array(entry["W"]).shape == (39, 12)
      steps = entry["rollout_steps"]
      assert len(steps) == ROLLOUTS and all(1 <= n <= 75 for n in steps) and entry["samples"] == sum(steps)
      curve = np.array(entry["vaf_curve"])
      assert curve.shape == (20,) and np.all(np.diff(curve) >= 0) and curve[-1] <= 100
      assert entry["vaf"] == curve[11]
  for name in ("vaf.png", f"similarity_{label.replace('/', '_')}.png", "similarity_random.png"):
    assert _png_ok(out / name), name


def test_recorded_tasks_default_to_the_checkpoints(prior):
  activations, length = synergy.record_activations(str(prior.checkpoint), rollouts=1)
  assert list(activations) == list(TASKS) and length == 75
  assert all(len(rollouts) == 1 and rollouts[0].shape[1] == 39 for rollouts in activations.values())
  assert all(np.all((a >= 0) & (a <= 1)) for rollouts in activations.values() for a in rollouts)


def test_synergy_rejects_unknown_policy_and_empty_input(capsys):
  assert cli.main(["synergy", "--policy", "expert.pt"]) == 2
  assert "unknown policy 'expert.pt' for --policy; accepted: random, zero" in capsys.readouterr().err
  assert cli.main(["synergy"]) == 2
  assert "nothing to analyse" in capsys.readouterr().err


def test_synergy_keeps_episodes_that_ended_early(monkeypatch, tmp_path, capsys):
  rng = np.random.default_rng(0)
  recorded = {task: [rng.random((75, 39)), rng.random((30, 39))] for task in TASKS}
  monkeypatch.setattr(synergy, "record_activations", lambda *args: (recorded, 75))
  synergy.main(synergy.SynergyArgs(policy=("zero",), out=tmp_path, n_synergies=2, max_synergies=3))
  assert "zero: 2 of 4 episodes terminated early (shortest 30 of 75 steps)" in capsys.readouterr().out
  per_task = json.loads((tmp_path / "synergy.json").read_text())["results"]["zero"]["per_task"]
  assert all(entry["rollout_steps"] == [75, 30] and entry["samples"] == 105 for entry in per_task.values())


@pytest.fixture(scope="module")
def sweep(prior, tmp_path_factory):
  """A run directory holding a noise sweep written by `myodex eval`, with comma-separated levels."""
  run = tmp_path_factory.mktemp("sweep")
  argv = ["eval", "--checkpoint", str(prior.checkpoint), "--episodes", "1", "--label", "MyoDex-14", "--kind", "finetune"]
  # Zero is not the first level, so that the test below shows noisy evaluations leave it untouched.
  assert cli.main(argv + ["--noise-mm", "50,0", "100", "--json", str(run / "eval")]) == 0
  return run


def test_noise_sweep_plots_and_its_zero_row_is_plain_eval(prior, sweep, tmp_path):
  eval_dir = sweep / "eval"
  assert sorted(p.name for p in eval_dir.glob("*.json")) == [f"MyoDex-14_noise{mm}mm.json" for mm in (0, 100, 50)]
  assert _png_ok(eval_dir / "noise.png")
  plain = evaluate(prior.checkpoint, episodes=1, kind="finetune", label="MyoDex-14", out_dir=tmp_path)
  assert json.loads((eval_dir / "MyoDex-14_noise0mm.json").read_text()) == plain[0.0]
  assert not (tmp_path / "noise.png").exists()


def test_eval_on_one_thread_measures_what_every_core_does(prior, sweep, tmp_path, monkeypatch):
  threads = []
  build = MujocoPhysics.__init__

  def recording_build(self, mixed, device, cfg):
    build(self, mixed, device, cfg)
    threads.append(len(self._datas))

  monkeypatch.setattr(MujocoPhysics, "__init__", recording_build)
  argv = ["eval", "--checkpoint", str(prior.checkpoint), "--episodes", "1", "--label", "MyoDex-14", "--kind", "finetune"]
  assert cli.main(argv + ["--nthread", "1", "--json", str(tmp_path)]) == 0
  # The sweep's evaluation used every core (its two worlds on up to two threads).
  assert threads == [1]
  name = "MyoDex-14_noise0mm.json"
  assert json.loads((tmp_path / name).read_text()) == json.loads((sweep / "eval" / name).read_text())


def test_eval_of_several_checkpoints_scores_each_as_alone(prior, sweep, tmp_path):
  # A second checkpoint of the same environment: the prior's weights halved, as if saved at iteration 1.
  data = runner_lib.load_checkpoint(prior.checkpoint)
  data["actor_state_dict"] = {k: v / 2 if k.startswith("mlp.") else v for k, v in data["actor_state_dict"].items()}
  data["infos"]["iteration"] = 1
  (tmp_path / "run").mkdir()
  other = runner_lib.atomic_save(data, tmp_path / "run" / "model_1.pt")
  argv = ["eval", "--episodes", "1", "--label", "MyoDex-14", "--kind", "finetune", "--json", str(tmp_path / "both")]
  assert cli.main(argv + ["--checkpoint", str(other), str(prior.checkpoint)]) == 0
  name = "MyoDex-14_noise0mm.json"
  alone = evaluate(other, episodes=1, kind="finetune", label="MyoDex-14", out_dir=tmp_path / "alone")[0.0]
  assert json.loads((tmp_path / "both" / "iter1" / name).read_text()) == alone
  # One environment served both, and the second policy's episodes are what the sweep measured of it alone.
  both = json.loads((tmp_path / "both" / "iter2" / name).read_text())
  assert both == json.loads((sweep / "eval" / name).read_text())
  assert alone["tasks"] != both["tasks"]


def test_eval_refuses_checkpoints_of_different_environments(prior, tmp_path, capsys):
  data = runner_lib.load_checkpoint(prior.checkpoint)
  data["infos"]["env"]["actions"]["arm"] = "residual"
  other = runner_lib.atomic_save(data, tmp_path / "residual.pt")
  assert cli.main(["eval", "--checkpoint", str(prior.checkpoint), str(other), "--json", str(tmp_path)]) == 2
  assert f"checkpoint {other} was trained in another environment than {prior.checkpoint}" in capsys.readouterr().err
  # A checkpoint of one of the prior's tasks only: evaluated beside the prior it would be scored on both.
  data = runner_lib.load_checkpoint(prior.checkpoint)
  data["infos"]["tasks"] = [TASKS[0]]
  one_task = runner_lib.atomic_save(data, tmp_path / "one_task.pt")
  assert cli.main(["eval", "--checkpoint", str(prior.checkpoint), str(one_task), "--json", str(tmp_path)]) == 2
  assert f"checkpoint {one_task} was trained in another environment" in capsys.readouterr().err
  # latest.pt and model_2.pt are the same iteration's: their documents would overwrite each other.
  assert cli.main(["eval", "--checkpoint", str(prior.checkpoint), str(prior.run_dir / "model_2.pt"), "--json", str(tmp_path)]) == 2
  assert f"{prior.run_dir / 'model_2.pt'} would write the same eval documents" in capsys.readouterr().err


def test_report_from_run_directories(prior, sweep):
  (sweep / "config.json").write_text("{}")
  out = sweep / "docs" / "results.md"
  assert cli.main(["report", "--runs", str(sweep), str(prior.run_dir), "--out", str(out)]) == 0
  lines = out.read_text().splitlines()
  files = [line.split(" | ")[0] for line in lines if line.startswith("| ../eval/")]
  assert files == [f"| ../eval/MyoDex-14_noise{mm}mm.json" for mm in (0, 100, 50)]
  assert any(line.startswith("| MyoDex-14 | 0/2 | ") or line.startswith("| MyoDex-14 | 1/2 | ") for line in lines)
  assert sum(line.startswith(("| cup-drink1 | pretrain |", "| airplane-fly1 | pretrain |")) for line in lines) == 2
  assert "![noise](../eval/noise.png)" in lines
  assert any(line.startswith("![curve](") and line.endswith(f"{prior.run_dir.name}/curve.png)") for line in lines)


def test_report_rejects_a_missing_run_directory(tmp_path, capsys):
  assert cli.main(["report", "--runs", str(tmp_path / "none"), "--out", str(tmp_path / "r.md")]) == 2
  assert "run directory" in capsys.readouterr().err


def test_eval_prints_each_task_and_the_mean():
  from myodex_warp.training.eval_format import summary

  task = lambda s, e, o, solved: {"success": s, "error": e, "orientation": o, "solved": solved, "episodes": 64}  # noqa: E731
  doc = {
    "label": "MyoDex-14", "kind": "prior", "samples": 51200000, "noise_mm": 0.0,
    "tasks": {"cup-drink1": task(0.8131, 0.0123, 0.31, True), "airplane-pass1": task(0.1867, 0.04384, 0.1222, False)},
    "mean": {"success": 0.4996, "error": 0.02807, "orientation": 0.2161, "solved": 1, "num_tasks": 2},
  }  # fmt: skip
  assert summary(doc).splitlines() == [
    "MyoDex-14 (prior, 51200000 samples, noise 0 mm):",
    "  cup-drink1      S 0.813  E   12.3 mm  O 0.310 rad  64 episodes, solved",
    "  airplane-pass1  S 0.187  E   43.8 mm  O 0.122 rad  64 episodes",
    "  mean            S 0.500  E   28.1 mm  O 0.216 rad  solved 1/2",
  ]
