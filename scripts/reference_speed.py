"""How fast MyoSuite's references move the object, beside TCDM's trajectories of the same motions.

For each MyoDM task with an Adroit twin (`adroit/<name>`): frames, duration, the object's path length and peak
speed in MyoSuite 2.12.2's reference (its `time`, 0.02 s a frame) and in TCDM's trajectory (25 Hz, 0.04 s a
frame), and the ratio of the durations.

    python scripts/reference_speed.py --tasks pretrain14 --json docs/bench/cpu_2026-12-17_reference_speed.json
"""

from __future__ import annotations

import argparse
import json

import numpy as np

from myodex_warp.files import atomic_write_text
from myodex_warp.sim import adroit
from myodex_warp.sim.scene import reference_path
from myodex_warp.tasks import registry
from myodex_warp.tasks.reference import load_reference
from myodex_warp.tasks.tcdm import load_trajectory

TCDM_FRAME = 0.04
"""Seconds between TCDM's frames (its 25 Hz control)."""


def motion(positions: np.ndarray, times: np.ndarray) -> dict[str, float]:
  """Frames, duration (s), path length (m) and peak speed (m/s) of object positions (nframe, 3) at `times`."""
  steps = np.linalg.norm(np.diff(positions, axis=0), axis=1)
  return {
    "frames": len(positions),
    "duration": float(times[-1] - times[0]),
    "path": float(steps.sum()),
    "peak_speed": float((steps / np.diff(times)).max()),
  }


def main() -> None:
  parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
  parser.add_argument("--tasks", nargs="*", default=["pretrain14"])
  parser.add_argument("--json", default="")
  args = parser.parse_args()
  rows = {}
  print(f"{'task':20s} {'MyoSuite: frames  s   path m  peak m/s':>40s} {'TCDM: frames  s   path m  peak m/s':>38s}  duration ratio")
  for task in registry.resolve(tuple(args.tasks)):
    reference = load_reference(reference_path(task))
    myosuite = motion(np.asarray(reference.object)[:, :3], np.asarray(reference.time))
    trajectory = load_trajectory(adroit.trajectory_path(registry.get_task(f"adroit/{task.name}").reference))
    tcdm_positions = np.asarray(trajectory.object)[:, :3]
    tcdm = motion(tcdm_positions, TCDM_FRAME * np.arange(len(tcdm_positions)))
    rows[task.name] = {"myosuite": myosuite, "tcdm": tcdm, "duration_ratio": tcdm["duration"] / myosuite["duration"]}
    cells = [f"{m['frames']:4d} {m['duration']:5.2f} {m['path']:6.2f} {m['peak_speed']:6.2f}" for m in (myosuite, tcdm)]
    print(f"{task.name:20s} {cells[0]:>40s} {cells[1]:>38s}  {rows[task.name]['duration_ratio']:5.2f}")
  if args.json:
    atomic_write_text(args.json, json.dumps(rows, indent=1))


if __name__ == "__main__":
  main()
