"""Trains (or evaluates) a single-task expert whose arm controls also carry the servo offsets that hold the mount.

A diagnostic, not an option of the environment (docs/training.md, "Where the mount ends episodes"): at the start
of every control step each of the arm's 6 position servos gets `(qfrc_bias - qfrc_gravcomp) / kp` of the state
it starts in added to the control the policy's action gave it (MuJoCo clips the sum to the ctrlrange), the
offsets with which `scripts/pregrasp_hold.py` holds the pre-grasp. It runs `train/single_task.py` on the MuJoCo C
backend; every flag is that script's. The run's config does not record the offsets, so keep such runs apart
(`--runner.log-root runs/bias_offsets`) and evaluate them through this script too (`eval` and then `myodex
eval`'s flags), so that the evaluation steps with the same offsets.

    python scripts/bias_offsets_train.py --device cpu --env.tasks hammer-use1 --env.reference-starts 0.5 \
      --env.actions.arm residual --runner.max-samples 250000 --runner.log-root runs/bias_offsets
    python scripts/bias_offsets_train.py eval --checkpoint runs/bias_offsets/<run>/model_200.pt --episodes 64
"""

from __future__ import annotations

import sys
from pathlib import Path

import mujoco

from myodex_warp.sim.physics.mujoco_c import MujocoPhysics
from myodex_warp.sim.robots import MYOHAND
from myodex_warp.training.config import run_script

sys.path.insert(0, str(Path(__file__).parent))
from light_mount_train import train_or_eval_on_mujoco_c  # noqa: E402

_step_world = MujocoPhysics._step_world


def _step_world_with_offsets(self: MujocoPhysics, w: int, d: mujoco.MjData) -> None:
  # mj_forward gives the bias force of the state the control step starts in, as mj_step1 would; the offsets go
  # into the controls the world's step then loads.
  m, arm = self._models[w], slice(0, MYOHAND.narm)
  self._load(w, d)
  mujoco.mj_forward(m, d)
  self._arrays["ctrl"][w, arm] += (d.qfrc_bias[arm] - d.qfrc_gravcomp[arm]) / m.actuator_gainprm[arm, 0]
  _step_world(self, w, d)


def _add_offsets() -> None:
  MujocoPhysics._step_world = _step_world_with_offsets


def main(argv: list[str] | None = None):
  return train_or_eval_on_mujoco_c("bias_offsets_train.py", argv, _add_offsets)


if __name__ == "__main__":
  run_script(main)
