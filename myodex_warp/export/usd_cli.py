"""`myodex export-usd`: run a policy in the batched environment and write the chosen worlds as a USD stage.

Only the chosen worlds' qpos, act and targets are copied to the host (on the GPU the rest never leaves it);
MuJoCo C recomputes their kinematics on the task's own model while writing.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from myodex_warp.errors import MyoDexError
from myodex_warp.export.usd import EXTENSIONS, UsdRollout, export_usd
from myodex_warp.training.rollout import RolloutEnvArgs, make_policy, rollout_env, run_rollout


@dataclass
class ExportUsdArgs(RolloutEnvArgs):
  """Export a rollout of a task as USD: hand, object, muscles coloured by activation, target ghost (at the target
  that `--targets` defines)."""

  out: str = "rollout.usdc"
  """Output file: .usd, .usda or .usdc."""
  checkpoint: str | None = None
  """A policy checkpoint (.pt); overrides --policy."""
  policy: str = "zero"
  """zero or random, when no checkpoint is given."""
  worlds: int = 1
  """Worlds laid out side by side."""


def main(args: ExportUsdArgs) -> dict:
  if Path(args.out).suffix not in EXTENSIONS:
    raise MyoDexError(f"--out {args.out!r} must end in one of {', '.join(EXTENSIONS)}")
  if args.worlds < 1:
    raise MyoDexError(f"--worlds must be at least 1, got {args.worlds}")
  env = rollout_env(args, args.worlds)
  policy_name = args.checkpoint or args.policy
  rec = run_rollout(env, make_policy(env, policy_name, seed=args.seed), args.steps)
  arrays = rec.arrays()
  success = (arrays["pos_err"] < 0.01).mean(0)
  rollout = UsdRollout(
    models=[env.mixed.singles[o] for o in env.mixed.world_object],
    qpos=arrays["qpos"],
    act=arrays["act"],
    target_pos=arrays["target"][..., :3],
    target_quat=arrays["target"][..., 3:],
    object_body=[env.object_body] * args.worlds,
    metadata={
      "tasks": ",".join(env.task_names[t] for t in env.world_task_np),
      "policy": policy_name,
      "success": float(np.mean(success)),
      "steps": args.steps,
      "targets": args.targets,
    },
  )
  info = export_usd(rollout, args.out)
  print(f"wrote {args.out}: {info['frames']} frames x {info['worlds']} worlds in {info['write_seconds']:.2f} s")
  return info
