"""Parallel compilation of the Warp modules a physics step launches, before the first step.

Warp compiles a module the first time one of its kernels launches, so the first `mujoco_warp.step` compiles
its modules one after another: about 310 s on a fresh GPU machine (NVRTC) and about a minute on Warp's CPU
device (docs/performance.md). The modules are independent of each other and Warp's compilers run outside the
GIL, so they can compile side by side, as `wp.force_load(max_workers=...)` does for the modules it knows of.
MuJoCo Warp, however, builds many of its kernels while a step runs (one per geom pair type, per solver setting,
per block size), so those modules do not exist before the step. `compile_kernels` therefore runs the step once
with Warp's launches recorded instead of run, then loads every recorded module from a pool of threads.

The trace runs no kernel. What it does run are the step's allocations and array copies, which move values
between arrays of the data it steps; called on freshly made data, as `WarpPhysics` does, they leave every
state field as make_data left it.

It relies on Warp's launch internals (`_normalize_launch_dim`, `_resolve_launch_block_dim`, generic-kernel
overloads), which is why warp-lang is pinned exactly in pyproject.toml.
"""

from __future__ import annotations

import contextlib
import os
from collections.abc import Callable, Iterator
from concurrent.futures import ThreadPoolExecutor

import warp as wp
from warp._src import context as wp_context

# (module, device alias, block_dim): one compiled variant of a module, as Module.load keys it.
Variant = tuple


@contextlib.contextmanager
def _recorded_launches(variants: dict[Variant, None]) -> Iterator[None]:
  """Within the block, Warp launches only record the variant they would load; graph conditionals run each body once."""

  def launch(kernel, dim, inputs=(), outputs=(), adj_inputs=(), adj_outputs=(), device=None, stream=None, block_dim=None, **_):
    # Warp loads nothing for an empty launch (a model without equality constraints, flexes or sensors).
    if wp_context._normalize_launch_dim(dim)[1] == 0:
      return
    device = stream.device if stream is not None else wp_context.runtime.get_device(device)
    if kernel.is_generic:
      kernel = kernel._add_normalized_overload(kernel.infer_argument_types([*inputs, *outputs]))
    variants[(kernel.module, device.alias, wp_context._resolve_launch_block_dim(device, block_dim))] = None

  def get_suggested_block_size(kernel, device=None):
    # The occupancy query loads the module's default variant; on the CPU it loads nothing.
    device = wp_context.runtime.get_device(device)
    if device.is_cuda:
      variants[(kernel.module, device.alias, kernel.module.options["block_dim"])] = None
    return (kernel.module.options["block_dim"], 1)

  def capture_if(condition, on_true=None, on_false=None, stream=None, **kwargs):
    for branch in (on_true, on_false):
      if callable(branch):
        branch(**kwargs)

  def capture_while(condition, while_body, stream=None, **kwargs):
    if callable(while_body):
      while_body(**kwargs)

  stubs = {"launch": launch, "get_suggested_block_size": get_suggested_block_size, "capture_if": capture_if, "capture_while": capture_while}
  # wp.launch_tiled calls the context module's own `launch`, so both namespaces are patched.
  saved = {(space, name): getattr(space, name) for space in (wp, wp_context) for name in stubs}
  try:
    for space, name in saved:
      setattr(space, name, stubs[name])
    yield
  finally:
    for (space, name), original in saved.items():
      setattr(space, name, original)


def compile_kernels(step: Callable[[], None], max_workers: int | None = None) -> int:
  """Compiles and loads every module variant that `step()` launches, `max_workers` at a time (None: all cores).

  Returns how many variants the step launches. A variant already in Warp's kernel cache only loads.
  """
  variants: dict[Variant, None] = {}
  with _recorded_launches(variants):
    step()
  with ThreadPoolExecutor(max_workers=max_workers or os.cpu_count() or 1) as pool:
    for future in [pool.submit(module.load, device, block_dim) for module, device, block_dim in variants]:
      future.result()
  return len(variants)
