"""One policy trained by two processes under torchrun (gloo on the CPU, MuJoCo C physics), and resumed by them.

The run is `tests/two_processes.py`: 2 iterations, then a resume to 3, of 4 worlds × 8 steps in each process.
60-120 s on 2 shared cores (the more, the busier they are), most of it two processes importing and building their
environments.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest
import torch
from tiny_runs import ROOT, STEPS
from two_processes import NUM_ENVS

from myodex_warp.distributed import Processes
from myodex_warp.errors import MyoDexError
from myodex_warp.training import runner as runner_lib

PROCESSES = 2
SAMPLES = PROCESSES * NUM_ENVS * STEPS
"""Samples of one iteration over both processes."""


def _equal(a, b) -> bool:
  """Whether two nested dicts of tensors and numbers (state dicts) hold exactly the same values."""
  if isinstance(a, dict):
    return a.keys() == b.keys() and all(_equal(a[k], b[k]) for k in a)
  if isinstance(a, list | tuple):
    return len(a) == len(b) and all(_equal(x, y) for x, y in zip(a, b))
  if isinstance(a, torch.Tensor):
    return torch.equal(a, b)
  return a == b


def test_processes_from_torchrun_environment(monkeypatch):
  monkeypatch.delenv("WORLD_SIZE", raising=False)
  assert Processes.from_env() == Processes(1, 0, 0) and Processes().device("cuda:1") == "cuda:1"
  for name, value in (("WORLD_SIZE", "4"), ("RANK", "3"), ("LOCAL_RANK", "1")):
    monkeypatch.setenv(name, value)
  processes = Processes.from_env()
  assert (processes.world_size, processes.rank, processes.local_rank, processes.main) == (4, 3, 1, False)
  assert processes.device("cuda") == "cuda:1" and processes.device("cpu") == "cpu"
  with pytest.raises(MyoDexError, match="device 'cuda:0' under torchrun: give --device cuda"):
    processes.device("cuda:0")
  monkeypatch.setenv("RANK", "4")
  with pytest.raises(MyoDexError, match=r"RANK 4 and LOCAL_RANK 1 must lie in \[0, WORLD_SIZE 4\)"):
    Processes.from_env()
  monkeypatch.setenv("RANK", "one")
  with pytest.raises(MyoDexError, match="must be integers"):
    Processes.from_env()


@pytest.fixture(scope="module")
def two(tmp_path_factory):
  out = tmp_path_factory.mktemp("torchrun")
  env = {**os.environ, "PYTHONPATH": str(ROOT), "OMP_NUM_THREADS": "1"}
  command = [sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc-per-node", str(PROCESSES), "tests/two_processes.py", str(out)]
  done = subprocess.run(command, cwd=ROOT, env=env, capture_output=True, text=True, timeout=400)
  assert done.returncode == 0, done.stdout[-3000:] + done.stderr[-3000:]
  dumps = {(rank, it): torch.load(out / "dumps" / f"rank{rank}_it{it}.pt", weights_only=False) for rank in range(PROCESSES) for it in (1, 2, 3)}
  return out, dumps, done.stdout


@pytest.mark.slow
def test_processes_hold_the_same_policy_after_every_update(two):
  _, dumps, _ = two
  for it in (1, 2, 3):
    first, second = dumps[0, it], dumps[1, it]
    for key in ("actor_state_dict", "critic_state_dict", "optimizer_state_dict", "learning_rate"):
      assert _equal(first[key], second[key]), (key, it)
    # rsl-rl's normalisers count every process's samples: both processes' storage at each update.
    for model in ("actor_state_dict", "critic_state_dict"):
      assert int(first[model]["obs_normalizer.count"]) == it * SAMPLES
    # The processes step worlds of their own (seeds offset by rank), so their rollouts differ.
    assert first["step_reward"] != second["step_reward"]
  # Each update changes the weights, so the equality above is not that of a policy that never moved.
  for it in (2, 3):
    assert not torch.equal(dumps[0, it]["actor_state_dict"]["mlp.0.weight"], dumps[0, it - 1]["actor_state_dict"]["mlp.0.weight"])


@pytest.mark.slow
def test_process_zero_writes_one_run_over_all_processes(two):
  out, dumps, stdout = two
  run_dir = out / "runs" / "two"
  names = {p.name for p in run_dir.iterdir()}
  events = {n for n in names if n.startswith("events.out.tfevents.")}
  # Process 0 alone writes: one event file per training call, nothing of the other process.
  assert len(events) == 2
  assert names - events == {"config.json", "versions.json", "metrics.jsonl", "latest.pt", "model_2.pt", "model_3.pt", "curve.png", ".lock"}
  assert stdout.count("it 2/2") == 1 and stdout.count("it 3/3") == 1
  records = runner_lib.read_jsonl(run_dir / "metrics.jsonl")
  assert [r["iteration"] for r in records] == [1, 2, 3]
  assert [r["samples"] for r in records] == [SAMPLES, 2 * SAMPLES, 3 * SAMPLES]
  assert all(r["processes"] == PROCESSES for r in records)
  for r in records:
    own = [dumps[rank, r["iteration"]] for rank in range(PROCESSES)]
    # Episodes and the mean reward per step are over both processes' worlds, from each one's own storage.
    assert r["episodes"] == sum(d["episodes"] for d in own)
    assert r["step_reward"] == pytest.approx(sum(d["step_reward"] for d in own) / PROCESSES, rel=1e-5)
    # So are the task metrics: the same in both processes, and counting the episodes of both.
    assert own[0]["tasks"] == own[1]["tasks"]
    assert sum(row["episodes"] for row in own[0]["tasks"].values()) == r["episodes"]
    keys = ("success", "error", "length", "lifted")
    assert r["tasks"] == {task: {k: row[k] for k in keys} for task, row in own[0]["tasks"].items()}
  assert any(r["episodes"] > 0 for r in records)
  assert json.loads((run_dir / "config.json").read_text())["env"]["num_envs"] == NUM_ENVS
  (resume,) = json.loads((run_dir / "versions.json").read_text())["resumes"]
  assert resume["iteration"] == 2
  # The checkpoint holds the policy both processes trained; the resume loaded it in both (iteration 3 agrees).
  latest = runner_lib.load_checkpoint(run_dir / "latest.pt")
  assert (latest["iter"], latest["infos"]["samples"]) == (3, 3 * SAMPLES)
  assert _equal(latest["actor_state_dict"], dumps[1, 3]["actor_state_dict"])
  # The fresh run of a taken name that process 0 refused, the other process refused as well.
  for rank in range(PROCESSES):
    assert "already holds a run" in (out / f"refused_rank{rank}.txt").read_text()
