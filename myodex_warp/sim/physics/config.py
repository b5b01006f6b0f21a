"""The physics settings (`PhysicsCfg`) and the checks of what they and the device name."""

from __future__ import annotations

from dataclasses import dataclass

import torch

from myodex_warp.errors import MyoDexError
from myodex_warp.sim.mixed import several_contacts


@dataclass
class PhysicsCfg:
  """Settings of the physics backend."""

  backend: str = "auto"
  """`warp` (MuJoCo Warp), `mujoco` (MuJoCo C on all CPU cores) or `auto`: mujoco on the CPU, warp on CUDA."""
  nsubstep: int = 10
  """Physics steps per control step (0.002 s each: the control step is 0.02 s)."""
  nconmax: int = 160
  """Contacts per world. Measured maxima on MyoDM scenes stay below 100 (docs/architecture.md)."""
  njmax: int = 600
  """Constraint rows per world."""
  naccdmax: int | None = None
  """Slots of the convex-collision buffer for all worlds; None lets MuJoCo Warp choose."""
  ccd_iterations: int | None = None
  """Override of the model's `opt.ccd_iterations` (35); it changes physics, so check parity first."""
  multiccd: bool = True
  """Several contacts per touching convex pair (MuJoCo 4's default, `mjDSBL_MULTICCD` clear): where a capsule's
  edge or a box's face lies on a mesh's face, the clipped polygon gives up to four contacts. False sets
  `mjDSBL_MULTICCD`: one contact per pair, as earlier MuJoCo releases (those of 2023, when the paper was
  written) computed unless their experimental enable flag `mjENBL_MULTICCD` was raised. It changes physics, so
  check parity first."""
  multiccd_objects: tuple[str, ...] = ()
  """With `multiccd` off, the objects whose worlds keep several contacts per pair, e.g. `wineglass`: its flat
  base rests on the table 7-9 mm elsewhere with one contact per pair (docs/performance.md). MuJoCo Warp sets
  the contact model for a whole model, so these worlds then step as a model of their own beside the others
  (`GroupedPhysics`); MuJoCo C sets it per world. With `multiccd` on every object has several, so they change
  nothing."""
  multiccd_njmax: int | None = None
  """Constraint rows per world of the worlds with several contacts per pair on MuJoCo Warp (None: `njmax`):
  those of `multiccd_objects`, or every world with `multiccd` on. Several contacts per pair give their grasps
  more rows than one does, and a buffer of rows costs time whether filled or not: `njmax` 960 for all 32000
  worlds of pretrain14 ran 3.9 % slower than 480, so only these worlds get the larger one (docs/performance.md)."""
  ccd_block_dim: int | None = None
  """Threads per block of MuJoCo Warp's convex-collision kernels (MuJoCo Warp's `block_dim.convex_ccd`, 64
  when None): a multiple of 32 from 32 to 256. It changes only how the GPU schedules GJK/EPA, not physics; 32
  ran 8 % slower than 64 on an H100 (docs/performance.md)."""
  skip_unused_kernels: bool = True
  """Skip the MuJoCo Warp kernels whose work no step of the model uses (`sim/unused_kernels.py`): the tendon wrap
  points, which only drawing reads (`d.wrap_xpos`, `wrap_obj`, `ten_wrapadr` and `ten_wrapnum` then stay zero;
  the USD export draws from MuJoCo C), and the tendon-armature terms of a model without tendon armature. Every
  other field is the same to the last bit; 4.7 % of a physics step's GPU time at 8192 worlds. False runs MuJoCo
  Warp's whole step."""
  graph: bool = True
  """Capture the control step in a CUDA graph (CUDA only)."""
  concurrent_groups: bool = False
  """On CUDA, step the groups of `GroupedPhysics` (the worlds of `multiccd_objects` beside the others) side by
  side, each on a CUDA stream of its own, instead of one after the other on one stream. A group of a few
  thousand worlds leaves most of the GPU idle on its own; beside the other group it fills what that one leaves.
  It changes only the order in which the GPU runs the two groups' kernels, not the physics."""
  compile_workers: int | None = None
  """Threads that compile MuJoCo Warp's kernels side by side before the first step (None: one per CPU core;
  1 compiles them one after another at their first launch, as Warp does by itself)."""
  nthread: int | None = None
  """Threads of the MuJoCo C backend; None uses every CPU core."""

  def several_contacts(self, obj: str) -> bool:
    """Whether the worlds of object `obj` step with several contacts per convex pair."""
    return several_contacts(obj, self.multiccd, self.multiccd_objects)

  def rows(self, several: bool) -> int:
    """Constraint rows per world on MuJoCo Warp of the worlds with several contacts per pair, or with one."""
    return (self.multiccd_njmax or self.njmax) if several else self.njmax

  def rows_option(self, several: bool) -> str:
    """The option that sets `rows(several)`, as overflow messages and warnings name it."""
    return "multiccd_njmax" if several and self.multiccd_njmax is not None else "njmax"


CCD_BLOCK_DIMS = (32, 64, 96, 128, 160, 192, 224, 256)


def check_multiccd_objects(cfg: PhysicsCfg) -> None:
  """Checks `PhysicsCfg.multiccd_objects` (known objects) and `multiccd_njmax` (at least 1, and some worlds with
  several contacts per pair to size)."""
  from myodex_warp.tasks import registry

  known = registry.objects(t for family in registry.families() for t in registry.all_tasks(family))
  unknown = [o for o in cfg.multiccd_objects if o not in known]
  if unknown:
    raise MyoDexError(f"multiccd_objects names unknown objects {unknown}; accepted: {', '.join(sorted(known))}")
  if cfg.multiccd_njmax is not None and cfg.multiccd_njmax < 1:
    raise MyoDexError(f"multiccd_njmax is {cfg.multiccd_njmax}; give at least 1 row per world, or None for njmax")
  if cfg.multiccd_njmax is not None and not (cfg.multiccd or cfg.multiccd_objects):
    raise MyoDexError(
      f"multiccd_njmax is {cfg.multiccd_njmax}, but with multiccd off no multiccd_objects name the worlds it sizes; "
      "name them (--env.physics.multiccd-objects wineglass on the training scripts) or leave multiccd_njmax unset "
      "and size every world's rows with njmax"
    )


def check_ccd_block_dim(block_dim: int | None) -> None:
  """Checks `PhysicsCfg.ccd_block_dim`: None, or a multiple of 32 (a warp) that MuJoCo Warp's launch bounds allow.

  The convex-collision kernels ask for at least 8 resident blocks per multiprocessor, and a multiprocessor
  holds 2048 threads, so a block of more than 256 threads cannot launch.
  """
  if block_dim is not None and block_dim not in CCD_BLOCK_DIMS:
    accepted = ", ".join(map(str, CCD_BLOCK_DIMS))
    raise MyoDexError(f"ccd_block_dim is {block_dim}; accepted: {accepted}, or None for MuJoCo Warp's 64")


def resolve_backend(backend: str, device: str) -> str:
  """`auto` picks MuJoCo C on the CPU and MuJoCo Warp on CUDA; anything else must be `warp` or `mujoco`."""
  if backend == "auto":
    return "warp" if device.startswith("cuda") else "mujoco"
  if backend not in ("warp", "mujoco"):
    raise MyoDexError(f"unknown physics backend {backend!r}; accepted: auto, warp, mujoco")
  if backend == "mujoco" and not device.startswith("cpu"):
    raise MyoDexError(f"the mujoco physics backend runs on the CPU, not on {device!r}; use --physics.backend warp")
  return backend


def check_device(device: str) -> str:
  """Checks that `device` is `cpu`, `cuda` or `cuda:N` and exists, and returns it."""
  if device == "cpu":
    return device
  if device == "cuda" or (device.startswith("cuda:") and device[5:].isdigit()):
    if not torch.cuda.is_available():
      raise MyoDexError(f"device {device!r} is not available here (no CUDA GPU found); accepted: cpu")
    index = int(device[5:]) if ":" in device else 0
    if index >= torch.cuda.device_count():
      raise MyoDexError(f"device {device!r} does not exist; accepted: cpu, " + ", ".join(f"cuda:{i}" for i in range(torch.cuda.device_count())))
    return device
  raise MyoDexError(f"unknown device {device!r}; accepted: cpu, cuda, cuda:N")
