"""Tests of the synergy analysis, the noise plot and the Markdown report, on synthetic data."""

from __future__ import annotations

import dataclasses
import json
import math

import numpy as np
import pytest
import torch

from myodex_warp import cli
from myodex_warp.analysis import noise, report, study, synergy
from myodex_warp.errors import MyoDexError
from myodex_warp.training.config import gpu_preset

NA = 39


def _low_rank(rank: int, T: int, rng: np.random.Generator, W: np.ndarray | None = None) -> np.ndarray:
  """Activations `(NA, T)` made of `rank` sparse synergies (or those of `W: (NA, rank)`) with sparse drive."""
  if W is None:
    W = rng.random((NA, rank)) * (rng.random((NA, rank)) < 0.35)
  H = np.maximum(rng.standard_normal((rank, T)), 0.0)
  return W @ H


def _png_ok(path) -> bool:
  return path.is_file() and path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and path.stat().st_size > 1000


def test_vaf_of_exact_and_empty_reconstruction():
  rng = np.random.default_rng(0)
  W, H = rng.random((NA, 3)), rng.random((3, 50))
  assert synergy.vaf(W @ H, W, H) == pytest.approx(100.0)
  assert synergy.vaf(W @ H, np.zeros_like(W), H) == pytest.approx(0.0)


def test_nmf_recovers_the_rank_of_synthetic_activations():
  rank = 4
  A = _low_rank(rank, 600, np.random.default_rng(1))
  W, H, fit_vaf = synergy.fit_synergies(A, rank)
  assert W.shape == (NA, rank) and H.shape == (rank, 600)
  np.testing.assert_allclose(np.linalg.norm(W, axis=0), 1.0)
  assert fit_vaf > 99.5
  assert synergy.vaf(A, W, H) == pytest.approx(fit_vaf)
  curve = synergy.vaf_curve(A, max_synergies=rank + 2)
  assert curve.shape == (rank + 2,)
  assert curve[rank - 1] > 99.5
  assert curve[rank - 3] < 98.0
  assert np.all(np.diff(curve) >= -1e-6)


def test_vaf_curve_is_monotone_where_independent_fits_are_not():
  # Dense random synergies of rank 4: independent NNDSVDa fits of 5 and 6 synergies explain less than 4 do.
  rng = np.random.default_rng(0)
  A = rng.random((NA, 4)) @ rng.random((4, 600))
  independent = np.array([synergy.fit_synergies(A, n)[2] for n in range(1, 7)])
  assert np.diff(independent).min() < -1e-5
  curve = synergy.vaf_curve(A, max_synergies=6)
  assert np.all(np.diff(curve) >= -1e-6)
  assert np.all(curve >= independent - 1e-9)


@pytest.mark.parametrize(
  "act, message",
  [
    (-np.ones((NA, 10)), "non-negative"),
    (np.zeros((NA, 10)), "all zero"),
    (np.ones(NA), "matrix"),
  ],
)
def test_fit_synergies_rejects_bad_activations(act, message):
  with pytest.raises(MyoDexError, match=message):
    synergy.fit_synergies(act, 2)


def test_fit_synergies_rejects_too_many_synergies():
  with pytest.raises(MyoDexError, match="between 1 and min"):
    synergy.fit_synergies(np.ones((NA, 5)), 6)


def test_cosine_similarity_and_shared_count_of_hand_made_synergies():
  W1 = np.eye(4)[:, :3]
  rotated = 0.7 * np.eye(4)[:, 1] + math.sqrt(1 - 0.7**2) * np.eye(4)[:, 3]
  W2 = 2.0 * np.column_stack([np.eye(4)[:, 0], rotated, np.eye(4)[:, 2]])
  expected = np.array([[1.0, 0.0, 0.0], [0.0, 0.7, 0.0], [0.0, 0.0, 1.0]])
  np.testing.assert_allclose(synergy.synergy_similarity(W1, W2), expected, atol=1e-12)
  assert synergy.shared_synergies(W1, W2) == 2
  assert synergy.shared_synergies(W1, W2, threshold=0.6) == 3
  assert synergy.shared_synergies(W1, W2[:, ::-1]) == 2


def test_shared_synergies_match_one_to_one():
  # Both synergies of W1 are within cos 0.95 of W2's only synergy, which can be shared once.
  W1 = np.array([[1.0, 0.95], [0.0, math.sqrt(1 - 0.95**2)]])
  W2 = np.array([[1.0], [0.0]])
  assert np.all(synergy.synergy_similarity(W1, W2) >= 0.8)
  assert synergy.shared_synergies(W1, W2) == 1
  assert synergy.shared_synergies(W2, W1) == 1


def test_similarity_of_a_zero_synergy_is_zero():
  W1 = np.array([[1.0, 0.0], [0.0, 0.0]])
  np.testing.assert_array_equal(synergy.synergy_similarity(W1, W1), [[1.0, 0.0], [0.0, 0.0]])


def test_similarity_rejects_different_muscle_counts():
  with pytest.raises(MyoDexError, match="same na"):
    synergy.synergy_similarity(np.ones((3, 2)), np.ones((4, 2)))


def _rollouts(A: np.ndarray, nrollout: int) -> np.ndarray:
  """`A: (NA, nrollout * T)` as `act: (nrollout, T, NA)`, the layout of recorded rollouts."""
  return A.T.reshape(nrollout, -1, A.shape[0])


def _checkpoint(seed: int) -> dict[str, np.ndarray]:
  """Three tasks: two driven by the same 4 synergies, one by different ones."""
  rng = np.random.default_rng(seed)
  common = rng.random((NA, 4)) * (rng.random((NA, 4)) < 0.35)
  return {
    "cup-drink1": _rollouts(_low_rank(4, 300, rng, common), 3),
    "cup-pour1": _rollouts(_low_rank(4, 300, rng, common), 3),
    "hammer-use1": _rollouts(_low_rank(4, 300, rng), 3),
  }


def test_analyse_finds_synergies_shared_between_tasks():
  result = synergy.analyse(_checkpoint(2), n_synergies=4, max_synergies=5)
  json.dumps(result)
  assert result["tasks"] == ["cup-drink1", "cup-pour1", "hammer-use1"]
  task = result["per_task"]["cup-drink1"]
  assert len(task["vaf_curve"]) == 5 and task["samples"] == 300
  assert np.array(task["W"]).shape == (NA, 4)
  assert task["vaf"] == task["vaf_curve"][3] > 99.5
  shared = np.array(result["shared"])
  np.testing.assert_array_equal(np.diag(shared), 4)
  np.testing.assert_array_equal(shared, shared.T)
  assert shared[0, 1] == 4 and shared[0, 2] < 4
  np.testing.assert_allclose(np.diag(result["cosine"]), 1.0)
  off_diagonal = [shared[0, 1], shared[0, 2], shared[1, 2]]
  assert result["mean_shared"] == pytest.approx(np.mean(off_diagonal))


def test_analyse_rejects_wrong_layout():
  with pytest.raises(MyoDexError, match="nrollout, T, na"):
    synergy.analyse({"cup-drink1": np.ones((NA, 100))})
  with pytest.raises(MyoDexError, match="max_synergies"):
    synergy.analyse({"cup-drink1": np.ones((1, 100, NA))}, n_synergies=5, max_synergies=4)


def test_synergy_main_writes_json_and_figures(tmp_path):
  for seed, name in ((3, "prior-2.5k"), (4, "prior 12.5k")):
    np.savez(tmp_path / f"{name}.npz", **_checkpoint(seed))
  args = synergy.SynergyArgs(
    activations=(tmp_path / "prior-2.5k.npz", tmp_path / "prior 12.5k.npz"), out=tmp_path / "out", n_synergies=3, max_synergies=4
  )
  written = synergy.main(args)
  names = sorted(p.name for p in written)
  assert names == ["similarity_prior-2.5k.png", "similarity_prior_12.5k.png", "synergy.json", "vaf.png"]
  assert all(_png_ok(p) for p in written if p.suffix == ".png")
  saved = json.loads((tmp_path / "out" / "synergy.json").read_text())
  assert saved["format"] == "myodex-synergy/1"
  assert sorted(saved["results"]) == ["prior 12.5k", "prior-2.5k"]


def test_load_activations_rejects_a_non_archive(tmp_path):
  path = tmp_path / "act.npz"
  path.write_text("not an archive")
  with pytest.raises(MyoDexError, match="act.npz"):
    synergy.load_activations(path)


def _task(success: float, iterations: int | None = None, samples: int | None = None) -> dict:
  return {
    "success": success,
    "error": 0.005,
    "orientation": 0.1,
    "solved": success >= 0.8,
    "episodes": 10,
    "samples_to_solve": samples,
    "iterations_to_solve": iterations,
  }


def _eval(kind: str, label: str, tasks: dict[str, dict], noise_mm: float = 0.0) -> dict:
  values = list(tasks.values())
  return {
    "format": "myodex-eval/1",
    "checkpoint": f"runs/{label}/model_12500.pt",
    "kind": kind,
    "label": label,
    "samples": 51200000,
    "iterations": 12500,
    "episodes": 10,
    "noise_mm": noise_mm,
    "tasks": tasks,
    "mean": {
      "success": float(np.mean([t["success"] for t in values])),
      "error": 0.005,
      "orientation": 0.1,
      "solved": sum(t["solved"] for t in values),
      "num_tasks": len(values),
    },
  }


def _write(tmp_path, name: str, doc: dict):
  path = tmp_path / name
  path.write_text(json.dumps(doc))
  return path


@pytest.fixture
def eval_files(tmp_path):
  """Experts on two held-out tasks (one file each) and a pretraining task, a student, two priors, a noisy run."""
  docs = {
    "expert_mouse.json": _eval("expert", "expert-mouse", {"mouse-lift": _task(0.9, 5000, 20480000)}),
    "expert_rest.json": _eval("scratch", "scratch", {"apple-lift": _task(0.3), "cup-drink1": _task(0.95, 3952)}),
    "student.json": _eval("student", "student", {"mouse-lift": _task(0.6), "apple-lift": _task(0.2)}),
    "myodex14.json": _eval("finetune", "MyoDex-14", {"mouse-lift": _task(0.9, 1880, 7700000), "apple-lift": _task(0.5)}),
    "myodex6.json": _eval(
      "finetune", "MyoDex-6", {"mouse-lift": _task(0.85, 2470), "apple-lift": _task(0.15), "airplane-lift": _task(1.0, 247)}
    ),
    "myodex14_noise.json": _eval("finetune", "MyoDex-14", {"mouse-lift": _task(0.1), "apple-lift": _task(0.0)}, noise_mm=50.0),
  }
  return [_write(tmp_path, name, doc) for name, doc in docs.items()]


def test_report_tables(tmp_path, eval_files):
  figure = tmp_path / "figs" / "vaf.png"
  figure.parent.mkdir()
  figure.write_bytes(b"\x89PNG\r\n\x1a\n")
  out = report.make_report(eval_files, tmp_path / "report.md", [figure])
  text = out.read_text()
  lines = text.splitlines()
  # Table 1: held-out tasks only (cup-drink1 is a pretraining task) and no noisy evaluation.
  assert "| Expert | 1/2 | 0.60 ± 0.30 | 5.0k ± 0 | 20.5M ± 0 | 22/43 | 0.69 ± 0.30 | 5.7k ± 1.5k |" in lines
  assert "| Student | 0/2 | 0.40 ± 0.20 | — | — | 13/43 | 0.54 ± 0.35 | 7.7k ± 1.9k |" in lines
  assert "| MyoDex | 1/2 | 0.70 ± 0.20 | 1.9k ± 0 | 7.7M ± 0 | 37/43 | 0.89 ± 0.25 | 1.9k ± 2.1k |" in lines
  # Table 2: the tasks both variants share; MyoDex-18 was not evaluated.
  assert "| MyoDex-6 | 1/2 | 0.50 ± 0.35 | 28/39 | 0.78 ± 0.32 |" in lines
  assert "| MyoDex-14 | 1/2 | 0.70 ± 0.20 | 37/39 | 0.92 ± 0.21 |" in lines
  assert "| MyoDex-18 | — | — | 34/39 | 0.91 ± 0.20 |" in lines
  # Per-task table: policies in report order, tasks in registry order, missing entries as dashes.
  header = "| Task | Set | " + " | ".join(
    f"{p} {c}" for p in ("Expert", "Student", "MyoDex-6", "MyoDex-14") for c in ("S", "E (mm)", "O (rad)", "solved", "it. to solve")
  )
  assert header + " | paper S @3k it. | paper it. to solve | paper expert it. to solve |" in lines
  missing = " | ".join(["—"] * 5)
  # The paper's Table A.2 as printed: cup-drink1 0.977471 at 3k, 247 and 3952 iterations; mouse-lift 1.0, 247, '-'.
  assert f"| cup-drink1 | pretrain | 0.95 | 5.0 | 0.10 | yes | 3952 | {missing} | {missing} | {missing} | 0.98 | 247 | 3952 |" in lines
  mouse = "| mouse-lift | held-out | 0.90 | 5.0 | 0.10 | yes | 5000 | 0.60 | 5.0 | 0.10 | no | — | 0.85 | 5.0 | 0.10 | yes | 2470 |"
  assert f"{mouse} 0.90 | 5.0 | 0.10 | yes | 1880 | 1.00 | 247 | — |" in lines
  tasks = [line.split(" | ")[0][2:] for line in lines if " | pretrain | " in line or " | held-out | " in line]
  assert tasks == ["airplane-lift", "apple-lift", "cup-drink1", "mouse-lift"]
  assert "![vaf](figs/vaf.png)" in lines
  # The fixture's documents record neither targets, action mapping nor mount: they were MyoSuite's.
  noisy = "| myodex14_noise.json | finetune | MyoDex-14 | runs/MyoDex-14/model_12500.pt | 12.5k | 51.2M | 50 | myosuite | absolute | MyoSuite | 2 | 0.05 |"
  assert noisy in lines


def test_report_main_without_baselines_shows_dashes(tmp_path, eval_files):
  out = report.main(report.ReportArgs(evals=(eval_files[3],), out=tmp_path / "sub" / "r.md"))
  lines = out.read_text().splitlines()
  assert "| Expert | — | — | — | — | 22/43 | 0.69 ± 0.30 | 5.7k ± 1.5k |" in lines
  assert "| MyoDex | 1/2 | 0.70 ± 0.20 | 1.9k ± 0 | 7.7M ± 0 | 37/43 | 0.89 ± 0.25 | 1.9k ± 2.1k |" in lines
  assert not any(line.startswith("| Task |") and "Expert" in line for line in lines)


def test_report_from_a_run_directory_finds_evals_and_figures(tmp_path, eval_files):
  (tmp_path / "config.json").write_text(json.dumps({"format": "other"}))
  (tmp_path / "notes.json").write_text("not JSON")
  figure = tmp_path / "synergy" / "vaf.png"
  figure.parent.mkdir()
  figure.write_bytes(b"\x89PNG\r\n\x1a\n")
  tables = lambda path: path.read_text().split("## Table 1")[1].split("## Figures")[0].strip()  # noqa: E731
  by_files = report.make_report(eval_files, tmp_path / "files.md")
  # A file both named and found under the run is reported once.
  by_run = report.main(report.ReportArgs(runs=(tmp_path,), evals=(eval_files[0],), out=tmp_path / "run.md"))
  assert tables(by_run) == tables(by_files)
  assert "![vaf](synergy/vaf.png)" in by_run.read_text().splitlines()


def test_report_rejects_a_task_reported_twice(tmp_path, eval_files):
  again = _write(tmp_path, "again.json", _eval("expert", "expert-mouse-2", {"mouse-lift": _task(0.7)}))
  with pytest.raises(MyoDexError, match="expert_mouse.json.*again.json"):
    report.make_report([*eval_files, again], tmp_path / "report.md")


def test_report_rejects_a_missing_figure(tmp_path, eval_files):
  with pytest.raises(MyoDexError, match="nope.png"):
    report.make_report(eval_files, tmp_path / "report.md", [tmp_path / "nope.png"])


def _set_task(**fields):
  """A change to the eval fixture that sets `fields` of its task."""
  return lambda doc: doc["tasks"]["mouse-lift"].update(fields)


@pytest.mark.parametrize(
  "change, message",
  [
    (lambda d: d.update(format="myodex-eval/0"), "expected format 'myodex-eval/1', got 'myodex-eval/0'"),
    (lambda d: d.pop("samples"), "missing 'samples'"),
    (lambda d: d.update(kind="teacher"), "unknown kind 'teacher'; accepted: "),
    (lambda d: d.update(label=""), "'label' is empty"),
    (lambda d: d.update(tasks={}), "'tasks' is empty"),
    (_set_task(success=1.5), "'success' must be in [0, 1]"),
    (_set_task(solved="yes"), "'solved' must be bool"),
    (_set_task(episodes=True), "'episodes' must be int"),
    (_set_task(error=-1), "'error' must not be negative"),
    (_set_task(iterations_to_solve=1.5), "'iterations_to_solve' must be int or null"),
    (_set_task(lifted=1.25), "'lifted' must be in [0, 1], got 1.25"),
    (lambda d: d["mean"].update(lifted="most"), "'lifted' must be float or null, got 'most'"),
    (lambda d: d["mean"].update(solved=0.5), "'solved' must be int"),
    (lambda d: d["mean"].update(solved=0), "'mean.solved' is 0 but 1 tasks are marked solved"),
    (lambda d: d["mean"].update(num_tasks=2), "'mean.num_tasks' is 2 but 1 tasks"),
    (lambda d: d.update(targets="com"), "unknown targets 'com'; accepted: myosuite, reachable"),
  ],
)
def test_load_eval_rejects_malformed_documents(tmp_path, change, message):
  doc = _eval("expert", "e", {"mouse-lift": _task(0.9)})
  change(doc)
  with pytest.raises(MyoDexError, match="bad_eval.json") as error:
    report.load_eval(_write(tmp_path, "bad_eval.json", doc))
  assert message in str(error.value)


@pytest.mark.parametrize("content, message", [("{not json", "not JSON"), ("[1, 2]", "not an eval document")])
def test_load_eval_rejects_files_that_are_not_documents(tmp_path, content, message):
  path = tmp_path / "bad_eval.json"
  path.write_text(content)
  with pytest.raises(MyoDexError, match=f"bad_eval.json: {message}"):
    report.load_eval(path)


def test_load_eval_rejects_a_missing_file(tmp_path):
  with pytest.raises(MyoDexError, match="absent.json: cannot read"):
    report.load_eval(tmp_path / "absent.json")


def test_load_eval_fills_optional_fields(tmp_path):
  doc = _eval("expert", "e", {"mouse-lift": _task(0.9)})
  del doc["tasks"]["mouse-lift"]["samples_to_solve"]
  loaded = report.load_eval(_write(tmp_path, "e.json", doc))
  assert loaded["tasks"]["mouse-lift"]["samples_to_solve"] is None
  # A document from before `targets` was recorded was evaluated on MyoSuite's.
  assert "targets" not in doc and loaded["targets"] == "myosuite"
  doc["targets"] = "reachable"
  assert report.load_eval(_write(tmp_path, "r.json", doc))["targets"] == "reachable"


def _sweep(label: str, successes: list[float]) -> list[dict]:
  levels = (0.0, 10.0, 50.0, 100.0)
  return [
    _eval("finetune", label, {"mouse-lift": _task(s), "apple-lift": _task(s / 2)}, noise_mm=n) for n, s in zip(levels, successes)
  ]


def test_noise_curve_and_plot(tmp_path):
  docs = _sweep("MyoDex-14", [0.9, 0.8, 0.7, 0.6])
  levels, mean, std = noise.noise_curve("MyoDex-14", docs[::-1])
  np.testing.assert_array_equal(levels, [0, 10, 50, 100])
  np.testing.assert_allclose(mean, [0.675, 0.6, 0.525, 0.45])
  np.testing.assert_allclose(std, [0.225, 0.2, 0.175, 0.15])
  sweeps = {"MyoDex-14": docs, "Expert": _sweep("Expert", [0.6, 0.4, 0.2, 0.1])}
  path = noise.plot_noise_sweep(sweeps, tmp_path / "noise.png")
  assert _png_ok(path)


def test_noise_main_groups_files_by_label(tmp_path):
  docs = _sweep("A", [0.9, 0.8, 0.7, 0.6]) + _sweep("B", [1, 1, 1, 1])
  files = [_write(tmp_path, f"{d['label']}_{d['noise_mm']:g}.json", d) for d in docs]
  assert _png_ok(noise.main(noise.NoiseArgs(evals=tuple(files), out=tmp_path / "n" / "noise.png")))


def test_noise_curve_rejects_different_tasks_per_level():
  docs = _sweep("A", [0.9, 0.8, 0.7, 0.6])
  del docs[2]["tasks"]["apple-lift"]
  with pytest.raises(MyoDexError, match="at 50 mm"):
    noise.noise_curve("A", docs)


def _study_run(tmp_path, name: str, config: dict, evals: dict[str, dict], hardware: str = "NVIDIA H100 80GB HBM3"):
  run = tmp_path / name
  (run / "eval").mkdir(parents=True)
  (run / "config.json").write_text(json.dumps(config))
  (run / "versions.json").write_text(json.dumps({"torch": "2.13.0", "hardware": hardware}))
  lines = [{"iteration": i, "samples": 98304 * i, "wall_time": 30.0 * i, "mean_success": 0.1 * i, "mean_error": 0.05 / i} for i in (1, 2, 3, 4)]
  (run / "metrics.jsonl").write_text("".join(json.dumps(line) + "\n" for line in lines))
  for file, doc in evals.items():
    _write(run / "eval", file, doc)
  return run


def test_study_rows_name_the_flags_over_the_preset_and_the_latest_evaluation(tmp_path):


  cfg = gpu_preset(("cup-drink1",))
  cfg.env.reference_starts, cfg.env.actions.arm, cfg.ppo.gamma = 0.5, "residual", 0.99
  # Booleans are flags as tyro spells them, the preset's False turned on and its True turned off.
  cfg.env.physics.multiccd, cfg.env.physics.graph = True, False
  cfg.runner.run_name, cfg.device = "rsi", "cuda"
  config = dataclasses.asdict(cfg)
  early = _eval("prior", "rsi", {"cup-drink1": _task(0.4)})
  late = _eval("prior", "rsi", {"cup-drink1": dict(_task(0.85), lifted=0.75)})
  late["mean"]["lifted"] = 0.75
  early["samples"], late["samples"] = 196608, 393216
  noisy = dict(_eval("prior", "rsi", {"cup-drink1": _task(0.1)}, noise_mm=50.0), samples=393216)
  run = _study_run(tmp_path, "rsi", config, {"a.json": late, "b.json": early, "c.json": noisy})
  # A config from before the preset was recorded is read against the preset it is closest to.
  old = dict(dataclasses.asdict(gpu_preset(("cup-drink1",))), preset="")
  old_run = _study_run(tmp_path, "old", old, {}, hardware="NVIDIA H200")
  out = tmp_path / "study"
  assert cli.main(["study", "--runs", str(run), str(old_run), "--out", str(out)]) == 0
  rows = json.loads(out.with_suffix(".json").read_text())
  assert [r["run"] for r in rows] == ["rsi", "old"]
  assert rows[0]["preset"] == "gpu"
  assert rows[0]["flags"] == [
    "--env.reference-starts 0.5",
    "--env.physics.multiccd",
    "--env.physics.no-graph",
    "--env.actions.arm residual",
    "--ppo.gamma 0.99",
    "--device cuda",
  ]
  assert (rows[0]["samples"], rows[0]["minutes"], rows[0]["hardware"]) == (393216, 2.0, "NVIDIA H100 80GB HBM3")
  assert rows[0]["eval"]["samples"] == 393216 and rows[0]["eval"]["mean"]["success"] == 0.85
  assert (rows[1]["preset"], rows[1]["flags"], rows[1]["eval"]) == ("gpu", [], None)
  md = out.with_suffix(".md").read_text()
  flags = "--env.reference-starts 0.5 --env.physics.multiccd --env.physics.no-graph --env.actions.arm residual --ppo.gamma 0.99 --device cuda"
  assert f"| rsi | `--preset gpu {flags}` |" in md
  assert "| NVIDIA H100 80GB HBM3 | 393.2k | 2.0 | 0.850 | 5.0 | 0.10 | 0.75 | 1/1 | 0.850 at 393.2k |" in md
  assert "| cup-drink1 | 0.85 / 5 / 0.10 / 0.75 | — |" in md
  assert out.with_suffix(".png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_study_names_a_learner_with_its_group(tmp_path):
  config = dataclasses.asdict(gpu_preset(("cup-drink1",)))
  plain = _study_run(tmp_path, "runs/cup", config, {})
  learners = [_study_run(tmp_path, f"{group}/finetune_cup-drink1", config, {}) for group in ("wide", "narrow")]
  for group in ("wide", "narrow"):
    (tmp_path / group / "config.json").write_text(json.dumps(config))
  out = tmp_path / "study"
  assert cli.main(["study", "--runs", str(plain), *map(str, learners), "--out", str(out)]) == 0
  assert [r["run"] for r in json.loads(out.with_suffix(".json").read_text())] == ["cup", "wide/finetune_cup-drink1", "narrow/finetune_cup-drink1"]


def test_study_keeps_the_best_evaluation_beside_the_latest(tmp_path):
  # S 0.3, 0.5, 0.5, 0.5, 0.2 at E 30, 30, 20, 20, 10 mm: the highest S, of it the lowest E, of those the later.
  docs = {}
  for i, (success, error) in enumerate([(0.3, 0.03), (0.5, 0.03), (0.5, 0.02), (0.5, 0.02), (0.2, 0.01)]):
    doc = _eval("expert", "ham", {"hammer-use1": dict(_task(success), error=error)})
    doc["mean"]["error"], doc["samples"], doc["checkpoint"] = error, 1000 * (i + 1), f"runs/ham/model_{i}.pt"
    docs[f"iter{i}.json"] = doc
  run = study.load_run(_study_run(tmp_path, "ham", dataclasses.asdict(gpu_preset(("hammer-use1",))), docs))
  assert run.best_eval["checkpoint"] == "runs/ham/model_3.pt" and run.evals[-1]["checkpoint"] == "runs/ham/model_4.pt"
  row = study.summary([run])[0]
  assert (row["best"]["checkpoint"], row["best"]["samples"], row["best"]["mean"]["success"]) == ("runs/ham/model_3.pt", 4000, 0.5)
  assert row["eval"]["samples"] == 5000
  assert "| 0.200 | 10.0 | 0.10 | — | 0/1 | 0.500 at 4.0k |" in study.markdown([row], None)


def test_collect_brings_a_groups_records_latest_and_best_checkpoints_as_weights(tmp_path):
  """`collect` (scripts/recipe_runs.sh): each learner of a group lands at its own path under the destination,
  with its records, eval documents, latest.pt and the checkpoint of its best evaluation, written without Adam's
  state; the group's own config travels beside them."""
  root, dest = tmp_path / "recipes", tmp_path / "results"
  group = root / "p14"
  group.mkdir(parents=True)
  (group / "config.json").write_text('{"group": true}')
  learners = []
  for name, best in (("expert_a", 1), ("expert_b", 2)):
    docs = {}
    for i, success in ((1, 0.6), (2, 0.4 if best == 1 else 0.9)):
      doc = _eval("expert", name, {"hammer-use1": _task(success)})
      doc["mean"]["success"], doc["samples"], doc["checkpoint"] = success, 1000 * i, str(group / name / f"model_{i}.pt")
      docs[f"iter{i}.json"] = doc
    run = _study_run(group, name, dataclasses.asdict(gpu_preset(("hammer-use1",))), docs)
    for i in (1, 2):
      checkpoint = {"actor_state_dict": {"w": torch.full((2,), float(i))}, "critic_state_dict": {}, "iter": i, "infos": {"kind": "expert"}}
      torch.save(dict(checkpoint, optimizer_state_dict={"adam": torch.zeros(1000)}), run / f"model_{i}.pt")
    (run / "latest.pt").write_bytes((run / "model_2.pt").read_bytes())
    learners.append(run)
  study.collect(learners, root, dest, weights_only=True, keep_best=True)
  assert json.loads((dest / "p14" / "config.json").read_text()) == {"group": True}
  for name, best in (("expert_a", 1), ("expert_b", 2)):
    where = dest / "p14" / name
    assert sorted(p.name for p in where.iterdir()) == sorted({"config.json", "eval", "latest.pt", "metrics.jsonl", "versions.json", f"model_{best}.pt"})
    assert sorted(p.name for p in (where / "eval").iterdir()) == ["iter1.json", "iter2.json"]
    kept = torch.load(where / f"model_{best}.pt", weights_only=False)
    assert "optimizer_state_dict" not in kept and torch.equal(kept["actor_state_dict"]["w"], torch.full((2,), float(best)))
    assert torch.load(where / "latest.pt", weights_only=False)["iter"] == 2
  # Without keep_best and weights_only only latest.pt travels, whole.
  study.collect(learners[:1], root, tmp_path / "whole", weights_only=False, keep_best=False)
  whole = tmp_path / "whole" / "p14" / "expert_a"
  assert not (whole / "model_1.pt").exists()
  assert (whole / "latest.pt").read_bytes() == (learners[0] / "latest.pt").read_bytes()


def test_study_names_the_checkpoint_a_fine_tune_started_from():
  # FinetuneCfg's fields beyond the preset's: the prior is how the run learns, the budgets only what it reports.
  config = dict(dataclasses.asdict(gpu_preset(("hammer-use1",))), prior="runs/ham/latest.pt", budgets=[4096000], solve_success=0.8)
  config["kind"] = "finetune"
  assert study.recipe_flags(config) == ("gpu", ["--prior runs/ham/latest.pt"])
  # The noise the fine-tune started from is a flag where it replaced the prior's, not at its default 0.
  assert study.recipe_flags(dict(config, noise_std=0.0)) == ("gpu", ["--prior runs/ham/latest.pt"])
  assert study.recipe_flags(dict(config, noise_std=0.1)) == ("gpu", ["--prior runs/ham/latest.pt", "--noise-std 0.1"])
  # A multi-task run records a prior too, "" when it started from scratch, which is then no flag.
  scratch = dict(dataclasses.asdict(gpu_preset(("pretrain14",))), prior="", noise_std=0.0)
  assert study.recipe_flags(scratch) == ("gpu", [])
  assert study.recipe_flags(dict(scratch, prior="runs/student/student.pt")) == ("gpu", ["--prior runs/student/student.pt"])


def test_study_rejects_a_directory_without_a_config(tmp_path, capsys):
  assert cli.main(["study", "--runs", str(tmp_path)]) == 2
  assert f"{tmp_path}: no config.json; give run directories written by training" in capsys.readouterr().err
