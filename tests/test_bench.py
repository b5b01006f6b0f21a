"""`myodex bench --device cpu` at a tiny size runs and writes the documented JSON."""

import json
import subprocess
import sys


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
  assert rows["warp"]["env_over_raw"] == rows["warp"]["env_steps_per_s"] / rows["warp"]["raw_steps_per_s"]
