"""`myodex export-usd`: run a policy in the batched environment and write the chosen worlds as a USD stage.

Only the chosen worlds' qpos, act and targets are copied to the host (on the GPU the rest never leaves it);
MuJoCo C recomputes their kinematics on the task's own model while writing.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from myodex_warp.errors import MyoDexError
from myodex_warp.export.recorded import RecordedArgs, record
from myodex_warp.export.usd import EXTENSIONS, UsdRollout, export_usd


@dataclass
class ExportUsdArgs(RecordedArgs):
  """Export a rollout of a task as USD: hand, object, muscles coloured by activation, target ghost."""

  out: str = "rollout.usdc"
  """Output file: .usd, .usda or .usdc."""


def main(args: ExportUsdArgs) -> dict:
  if Path(args.out).suffix not in EXTENSIONS:
    raise MyoDexError(f"--out {args.out!r} must end in one of {', '.join(EXTENSIONS)}")
  recorded = record(args)
  arrays = recorded.arrays
  success = (arrays["pos_err"] < 0.01).mean(0)
  rollout = UsdRollout(
    models=recorded.models,
    qpos=arrays["qpos"],
    act=arrays["act"],
    target_pos=arrays["target"][..., :3],
    target_quat=arrays["target"][..., 3:],
    object_body=[recorded.env.object_body] * args.worlds,
    metadata={
      "tasks": ",".join(recorded.tasks),
      "policy": recorded.policy,
      "success": float(np.mean(success)),
      "steps": args.steps,
      "targets": recorded.env.cfg.targets,
    },
    fps=recorded.fps,
  )
  info = export_usd(rollout, args.out)
  per_frame = 1e3 * info["write_seconds"] / (info["frames"] * info["worlds"])
  print(
    f"wrote {args.out}: {info['frames']} frames x {info['worlds']} worlds in {info['write_seconds']:.2f} s "
    f"({per_frame:.1f} ms a frame of a world)"
  )
  return info
