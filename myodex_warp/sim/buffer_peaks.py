"""The most MuJoCo Warp's contact and constraint buffers were asked to hold over many physics steps.

MuJoCo Warp counts each step's broadphase pairs (`d.ncollision`), contacts (`d.nacon`, both over all worlds) and
constraint rows (`d.nefc`, per world) with atomic adds that go on counting past the buffers: what does not fit
is dropped and flagged in `d.overflow`, but the counters hold what the step needed. Each step starts them again
from zero, so the counts left after a control step say nothing of its other physics steps, nor of the control
steps before. `buffer_peaks` runs after every physics step (inside the captured graph) and keeps the largest of
each, so that buffers can be sized from the busiest step of a whole training iteration (docs/reliability.md).
"""

from __future__ import annotations

import warp as wp


@wp.kernel
def _buffer_peaks(
  # Data in:
  ncollision_in: wp.array[int],
  nacon_in: wp.array[int],
  nefc_in: wp.array[int],
  # Data out:
  ncollision_peak_out: wp.array[int],
  nacon_peak_out: wp.array[int],
  nefc_peak_out: wp.array[int],
):
  worldid = wp.tid()
  nefc_peak_out[worldid] = wp.max(nefc_peak_out[worldid], nefc_in[worldid])
  if worldid == 0:
    ncollision_peak_out[0] = wp.max(ncollision_peak_out[0], ncollision_in[0])
    nacon_peak_out[0] = wp.max(nacon_peak_out[0], nacon_in[0])


def buffer_peaks(d, ncollision_peak: wp.array, nacon_peak: wp.array, nefc_peak: wp.array) -> None:
  """Raises the peaks to the counts of MuJoCo Warp data `d`'s last step.

  `ncollision_peak` and `nacon_peak` are (1,), totals over the worlds as MuJoCo Warp counts them; `nefc_peak` is
  (nworld,). Zero them to start a new span of steps.
  """
  wp.launch(
    _buffer_peaks,
    dim=d.nworld,
    inputs=[d.ncollision, d.nacon, d.nefc],
    outputs=[ncollision_peak, nacon_peak, nefc_peak],
  )
