"""TCDM's compensation of the robot's bias force on MuJoCo Warp: `qfrc_applied = qfrc_bias` on its first dofs.

TCDM sets `qfrc_applied[:30] = qfrc_bias[:30]` once per control step, from the state the control step starts
in, and holds it for the step's physics steps: the hand's gravity, Coriolis and centrifugal forces cancel. The
physics backends compute that bias with the first physics step's `step1` and set it before its `step2`
(`sim/physics`). MuJoCo's body `gravcomp` would cancel gravity alone, at every physics step; under exploring
actions the Coriolis part was as large as gravity's (docs/adroit.md), so it would change TCDM's dynamics.
"""

from __future__ import annotations

import warp as wp


@wp.kernel
def _applied_bias(
  # Data in:
  qfrc_bias_in: wp.array2d[float],
  # Data out:
  qfrc_applied_out: wp.array2d[float],
):
  worldid, dofid = wp.tid()
  qfrc_applied_out[worldid, dofid] = qfrc_bias_in[worldid, dofid]


def applied_bias(d, ndof: int) -> None:
  """Sets `d.qfrc_applied[:, :ndof]` (nworld, ndof) to `d.qfrc_bias[:, :ndof]` of MuJoCo Warp data `d`."""
  wp.launch(_applied_bias, dim=(d.nworld, ndof), inputs=[d.qfrc_bias], outputs=[d.qfrc_applied])
