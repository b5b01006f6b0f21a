"""Physics backends: the batched state the task terms read, and one control step of physics.

Every backend exposes the same torch tensors, so observation, reward, termination and reset terms are
written once:

  qpos           (nworld, nq)     joint positions
  qvel           (nworld, nv)     joint velocities
  act            (nworld, na)     muscle activations
  ctrl           (nworld, nu)     controls, written by the env before `step`
  actuator_force (nworld, nu)
  xipos          (nworld, nbody, 3)     body COM positions, consistent with qpos after `step`
  ximat          (nworld, nbody, 3, 3)  body inertial-frame orientations
  ten_length     (nworld, ntendon)      tendon lengths
  time           (nworld,)              simulation time

`step()` advances every world by `nsubstep` physics steps and refreshes the kinematics, so that `xipos` and
`ximat` describe the new qpos (MyoSuite computes its observation after an `mj_forward` of the new state).
`set_state(worlds, qpos, qvel)` resets the selected worlds as `mj_resetData` followed by setting qpos and qvel.

`WarpPhysics` runs MuJoCo Warp on CUDA (the control step captured in one CUDA graph) or on Warp's CPU device.
The tensors are zero-copy views of the MuJoCo Warp arrays, so writing `ctrl` in place feeds the captured
graph, and no step synchronises with the host.

`MujocoPhysics` runs MuJoCo C on every CPU core, 10-20 times faster than MuJoCo Warp on Warp's CPU device
(SPEC §6). Each world steps its own object's single-object model with a persistent MjData; the tensors are
zero-copy views of float64 numpy arrays that are the state, copied into each MjData before a step and back
after it. `make_physics` picks the backend that `PhysicsCfg.backend` asks for.
"""

from __future__ import annotations

import copy
import dataclasses
import os
import time
import warnings
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field

import mujoco
import numpy as np
import torch

from myodex_warp.errors import MyoDexError
from myodex_warp.sim.mixed import MixedModel, put_mixed, set_options, several_contacts, world_models, world_subset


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

# The tensors every backend exposes (the module docstring), by their MuJoCo names.
TENSORS = ("qpos", "qvel", "act", "ctrl", "actuator_force", "xipos", "ximat", "ten_length", "time")


def check_multiccd_objects(cfg: PhysicsCfg) -> None:
  """Checks `PhysicsCfg.multiccd_objects` (known objects) and `multiccd_njmax` (at least 1, and some worlds with
  several contacts per pair to size)."""
  from myodex_warp.tasks import registry

  known = registry.objects(registry.all_tasks())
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


@dataclass
class Overflow:
  """The most the buffers were asked to hold over the physics steps since the last report, and whether any
  buffer overflowed meanwhile.

  Buffers are sized from these counts (docs/reliability.md). They are what the steps needed, beyond the buffers
  too where one overflowed. MuJoCo Warp's contacts and broadphase pairs share buffers of `nconmax × nworld`
  slots, so `ncon_max` and `ncollision_max` are totals over the worlds, while MuJoCo C reports its busiest
  world's contacts; constraint rows are per world on both backends.
  """

  ncon_max: int = 0
  """Contacts: MuJoCo Warp's total over all worlds in its busiest step, MuJoCo C's most in one world."""
  nefc_max: int = 0
  """Constraint rows of the busiest world."""
  ncollision_max: int = 0
  """MuJoCo Warp's broadphase pairs, the total over all worlds in its busiest step (0 on MuJoCo C)."""
  overflowed: bool = False
  messages: list[str] = field(default_factory=list)
  groups: dict[str, Overflow] = field(default_factory=dict)
  """A `GroupedPhysics`'s report of each group of worlds, by the group's name; empty for one model."""

  def counts(self) -> dict:
    """The counts as a JSON-ready dict, with each group's own under `groups` where the worlds step in groups."""
    out = {"ncon_max": self.ncon_max, "nefc_max": self.nefc_max, "ncollision_max": self.ncollision_max}
    if self.groups:
      out["groups"] = {name: {**group.counts(), "overflowed": group.overflowed} for name, group in self.groups.items()}
    return out


class WarpPhysics:
  """MuJoCo Warp over a mixed model; see the module docstring for the tensors it exposes.

  The worlds share one buffer of contacts and broadphase pairs, `naconmax` slots (None: `cfg.nconmax` for each
  world); a group of a larger batch passes the whole batch's, and `label` (e.g. "of wineglass") and
  `njmax_option` say in its overflow messages which worlds overflowed and which option sizes their constraint
  rows (see `GroupedPhysics`). `own_stream` puts all of its device work on a CUDA stream of its own, so that it
  can run beside another group's (on the CPU it changes nothing).
  """

  def __init__(
    self,
    mixed: MixedModel,
    device: str,
    cfg: PhysicsCfg,
    naconmax: int | None = None,
    label: str = "",
    njmax_option: str = "njmax",
    own_stream: bool = False,
  ):
    import mujoco_warp as mjw
    import warp as wp

    from myodex_warp.sim import buffer_peaks, unused_kernels

    self._mjw = mjw
    self._wp = wp
    self._buffer_peaks = buffer_peaks.buffer_peaks
    self.cfg = cfg
    self.label = label
    self.njmax_option = njmax_option
    self.device = device
    self.nworld = mixed.nworld
    check_ccd_block_dim(cfg.ccd_block_dim)
    if cfg.multiccd_objects or cfg.multiccd_njmax is not None:
      raise MyoDexError(
        f"one WarpPhysics steps one contact model with one size of constraint rows, so it cannot take "
        f"multiccd_objects {list(cfg.multiccd_objects)} or multiccd_njmax {cfg.multiccd_njmax}; build the physics "
        "with make_physics, which steps the worlds of several contacts per pair as a group of their own"
      )
    if cfg.compile_workers is not None and cfg.compile_workers < 1:
      raise MyoDexError(f"compile_workers is {cfg.compile_workers}; give at least 1, or None for one per CPU core")
    if cfg.ccd_iterations is not None or not cfg.multiccd:
      # A copy keeps the caller's mixed model unchanged, as MujocoPhysics keeps its reference scenes.
      mixed = dataclasses.replace(mixed, model=copy.copy(mixed.model))
      set_options(mixed.model, cfg.ccd_iterations, cfg.multiccd)
    self.model_host = mixed.model
    wp.config.quiet = True
    wp.init()
    self._wp_device = wp.get_device(device)
    self._stream = wp.Stream(self._wp_device) if own_stream and self._wp_device.is_cuda else None
    with self._scope():
      self.m = put_mixed(mixed, self._wp_device)
      if cfg.ccd_block_dim is not None:
        self.m.block_dim.convex_ccd = cfg.ccd_block_dim
      # Decided once from the model, so that every step and the captured graph skip the same work.
      stand_ins = unused_kernels.unused_kernels(self.m) if cfg.skip_unused_kernels else {}
      self.skipped = tuple(stand_ins)
      self._skipping = lambda: unused_kernels.skipping(stand_ins)
      self.d = mjw.make_data(
        mixed.model, nworld=self.nworld, nconmax=cfg.nconmax, njmax=cfg.njmax, naconmax=naconmax, naccdmax=cfg.naccdmax
      )
      # Broadphase pairs and contacts (1,) and constraint rows (nworld,): the most since the last report.
      self._peaks = (wp.zeros(1, dtype=int), wp.zeros(1, dtype=int), wp.zeros(self.nworld, dtype=int))
      if cfg.compile_workers != 1:
        from myodex_warp.sim.compile import compile_kernels

        # The control step traced on the fresh data, before any state is written (see sim/compile.py).
        compile_kernels(self._substeps, cfg.compile_workers)
    view = wp.to_torch
    for name in TENSORS:
      setattr(self, name, view(getattr(self.d, name)))
    self._qacc_warmstart = view(self.d.qacc_warmstart)
    self._graph = None
    self._use_graph = cfg.graph and self._wp_device.is_cuda

  def _scope(self):
    """The device, and this physics' own stream if it has one, for the Warp work inside the context.

    Warp's streams are blocking: their work waits for what torch queued before it on the legacy default
    stream, and torch's later work waits for theirs. That orders the env's writes of `ctrl`, the step and the
    reads of its state without events. The own stream does not wait for the device's current stream on entry
    (`sync_enter=False`), since that is where the other group was just launched.
    """
    if self._stream is None:
      return self._wp.ScopedDevice(self._wp_device)
    return self._wp.ScopedStream(self._stream, sync_enter=False)

  def _substeps(self) -> None:
    with self._skipping():
      for _ in range(self.cfg.nsubstep):
        self._mjw.step(self.m, self.d)
        self._buffer_peaks(self.d, *self._peaks)
    # mj_step leaves the kinematics of the state before its last integration; refresh them so that the
    # task terms read the pose of the new qpos, as MyoSuite does after its mj_forward.
    self._mjw.kinematics(self.m, self.d)

  def step(self) -> None:
    wp = self._wp
    with self._scope():
      if not self._use_graph:
        self._substeps()
        return
      if self._graph is None:
        # The first launch compiles and loads every kernel; capture only afterwards.
        self._substeps()
        with wp.ScopedCapture() as capture:
          self._substeps()
        self._graph = capture.graph
        return
      wp.capture_launch(self._graph)

  def set_state(self, mask: torch.Tensor, qpos: torch.Tensor, qvel: torch.Tensor) -> None:
    """Resets the worlds of `mask` (nworld,) to rows of qpos (nworld, nq) and qvel (nworld, nv).

    As `mj_resetData` followed by setting qpos and qvel: act, ctrl, time and the solver warmstart are zeroed.
    Rows are selected with `torch.where`, not boolean indexing, so no step synchronises with the device.
    """
    # torch.where rather than multiplying by the mask: a world reset for non-finite state holds NaN.
    for target, value in ((self.qpos, qpos), (self.qvel, qvel), (self.act, 0.0), (self.ctrl, 0.0), (self._qacc_warmstart, 0.0)):
      value = value.to(target.dtype) if isinstance(value, torch.Tensor) else torch.zeros((), dtype=target.dtype, device=target.device)
      target.copy_(torch.where(mask[:, None], value, target))
    self.time.copy_(torch.where(mask, torch.zeros_like(self.time), self.time))
    self.forward()

  def forward(self) -> None:
    """Recomputes the kinematics of the current qpos of every world."""
    with self._scope():
      self._mjw.kinematics(self.m, self.d)

  def overflow(self) -> Overflow:
    """Reads and clears MuJoCo Warp's per-world overflow bitmask and the peaks of the buffer counters.

    It synchronises with the device, so call it once per iteration, not per step. Reaching the solver's
    iteration limit is not an overflow and is ignored. An overflow is also issued as a warning, as
    MujocoPhysics does for a full arena.
    """
    from mujoco_warp._src.types import OverflowType

    with self._scope():
      flags = int(np.bitwise_or.reduce(self.d.overflow.numpy()))
      self.d.overflow.zero_()
      ncollision, nacon, nefc = (int(peak.numpy().max()) for peak in self._peaks)
      for peak in self._peaks:
        peak.zero_()
    flags &= ~int(OverflowType.ITERATIONS | OverflowType.LS_ITERATIONS)
    out = Overflow(ncon_max=nacon, nefc_max=nefc, ncollision_max=ncollision)
    if flags:
      out.overflowed = True
      names = [f.name for f in OverflowType if f.value and f.value != OverflowType.ALL and flags & f.value]
      where = f" in the worlds {self.label}" if self.label else ""
      out.messages.append(
        f"MuJoCo Warp buffers overflowed{where} ({', '.join(names)}): results are wrong; since the last report the "
        f"busiest world needed {nefc} constraint rows and the worlds together {nacon} contacts and {ncollision} "
        f"broadphase pairs, of {self.d.naconmax} slots; raise physics.nconmax (now {self.cfg.nconmax} "
        f"per world), physics.{self.njmax_option} (now {self.cfg.njmax}) or physics.naccdmax (on the training "
        "scripts --env.physics.nconmax and so on)"
      )
      warnings.warn(out.messages[0], stacklevel=2)
    return out


# MjData fields a world's state lives in between steps: read into an MjData before a step, written back after.
_STATE_FIELDS = ("qpos", "qvel", "act", "ctrl", "qacc_warmstart")
# Fields only written back: what the task terms and tests read of the last step.
_RESULT_FIELDS = ("actuator_force", "ten_length", "xipos", "ximat")
_ARENA_WARNINGS = {mujoco.mjtWarning.mjWARN_CONTACTFULL: "contacts", mujoco.mjtWarning.mjWARN_CNSTRFULL: "constraints"}


class MujocoPhysics:
  """MuJoCo C on every CPU core over the worlds of a mixed model; see the module docstring for the tensors.

  World w steps `mixed.singles[mixed.world_object[w]]`, the exact model of its task, whose body ids are those
  of the mixed model. Each world's state (qpos, qvel, act, ctrl, the solver warmstart, time) lives in numpy
  mirrors. A step loads a world into its thread's MjData, calls `mj_step(m, d, nstep)` (the bindings release
  the GIL) and writes the state back: `mj_step` on a persistent MjData, to the last bit, with one MjData per
  thread instead of one per world (each reserves a 57 MB arena), as `mujoco.rollout` works.

  The threads' MjData are made from the mixed model, which holds every object's geoms: each of its arrays is
  at least as large as the same array of any object's own model, so one MjData serves worlds of every object,
  and stepping an object's model on it is bit-identical to stepping it on an MjData of its own
  (tests/test_mujoco_backend.py).

  Worlds of different objects cost up to twice each other (a wineglass has 34 convex pieces, an airplane 8),
  so the threads, the caller's among them, take worlds one at a time from a shared queue ordered by the cost of
  each world's previous step, the dearest first; no thread idles while another still has several worlds left.
  """

  def __init__(self, mixed: MixedModel, device: str, cfg: PhysicsCfg):
    resolve_backend("mujoco", device)
    self.cfg = cfg
    self.device = device
    self.nworld = mixed.nworld
    self.model_host = mixed.model
    check_multiccd_objects(cfg)
    self._models = world_models(mixed, cfg.ccd_iterations, cfg.multiccd, cfg.multiccd_objects)
    # MuJoCo C resets a world whose qpos, qvel or qacc turns non-finite to qpos0 and steps on, which would hide
    # the blow-up from the env's non-finite check; MuJoCo Warp has no auto-reset, so both backends now keep NaN.
    for model in self._models:
      model.opt.disableflags |= mujoco.mjtDisableBit.mjDSBL_AUTORESET
    if cfg.nthread is not None and cfg.nthread < 1:
      raise MyoDexError(f"--physics.nthread must be at least 1 or unset (every CPU core), got {cfg.nthread}")
    nthread = min(cfg.nthread or os.cpu_count() or 1, self.nworld)
    self._datas = [mujoco.MjData(mixed.model) for _ in range(nthread)]
    # The caller's thread is one of the nthread: it works instead of waiting for the pool.
    self._pool = ThreadPoolExecutor(nthread - 1, thread_name_prefix="mujoco-physics") if nthread > 1 else None
    self._cost = np.zeros(self.nworld)
    # The mixed model has the objects' bodies, joints, actuators and tendons, so these shapes are every world's.
    self._arrays = {name: np.zeros((self.nworld, *getattr(self._datas[0], name).shape)) for name in _STATE_FIELDS + _RESULT_FIELDS}
    self._arrays["ximat"] = self._arrays["ximat"].reshape(self.nworld, -1, 3, 3)
    self._time = np.zeros(self.nworld)
    # Contacts and constraint rows of each world: the most since the last report.
    self._ncon = np.zeros(self.nworld, dtype=np.int64)
    self._nefc = np.zeros(self.nworld, dtype=np.int64)
    view = torch.from_numpy
    self.qpos = view(self._arrays["qpos"])
    self.qvel = view(self._arrays["qvel"])
    self.act = view(self._arrays["act"])
    self.ctrl = view(self._arrays["ctrl"])
    self.actuator_force = view(self._arrays["actuator_force"])
    self.xipos = view(self._arrays["xipos"])
    self.ximat = view(self._arrays["ximat"])
    self.ten_length = view(self._arrays["ten_length"])
    self.time = view(self._time)
    self._warmstart = self._arrays["qacc_warmstart"]
    # Every world starts at its model's qpos0 with zero velocity, as MuJoCo Warp's make_data does.
    self.qpos.copy_(torch.from_numpy(np.stack([m.qpos0 for m in self._models])))
    self.forward()

  def _load(self, w: int, d: mujoco.MjData) -> None:
    for name in _STATE_FIELDS:
      np.copyto(getattr(d, name), self._arrays[name][w])
    d.time = self._time[w]

  def _store(self, w: int, d: mujoco.MjData) -> None:
    for name in _STATE_FIELDS + _RESULT_FIELDS:
      np.copyto(self._arrays[name][w], getattr(d, name).reshape(self._arrays[name][w].shape))
    self._time[w] = d.time

  def _step_world(self, w: int, d: mujoco.MjData) -> None:
    m = self._models[w]
    start = time.perf_counter()
    self._load(w, d)
    try:
      # One physics step a call, so that the counts of every step reach the peaks (no slower than nstep: the
      # call costs microseconds against a step's tenth of a millisecond).
      for _ in range(self.cfg.nsubstep):
        mujoco.mj_step(m, d)
        self._ncon[w] = max(self._ncon[w], d.ncon)
        self._nefc[w] = max(self._nefc[w], d.nefc)
    except mujoco.FatalError:
      # A degenerate state can make MuJoCo give up (e.g. "xaxis of contact frame undefined"). The world is
      # reported as non-finite, which the environment resets and counts, rather than ending the whole batch.
      mujoco.mj_resetData(m, d)
      self._store(w, d)
      self.qpos[w] = float("nan")
      return
    # mj_step leaves the kinematics of the state before its last integration; refresh them so that the
    # task terms read the pose of the new qpos, as MyoSuite does after its mj_forward.
    mujoco.mj_kinematics(m, d)
    self._store(w, d)
    self._cost[w] = time.perf_counter() - start

  def _kinematics_world(self, w: int, d: mujoco.MjData) -> None:
    m = self._models[w]
    self._load(w, d)
    mujoco.mj_kinematics(m, d)
    self._store(w, d)

  def _run(self, work, worlds: np.ndarray) -> None:
    """Runs `work(w, d)` for every world of `worlds` on all threads, and re-raises the first error.

    Each thread takes the next world from one shared iterator (its `next` is atomic under the GIL).
    """
    queue = iter(worlds.tolist())

    def drain(d: mujoco.MjData) -> None:
      for w in queue:
        work(w, d)

    futures = [self._pool.submit(drain, d) for d in self._datas[1:]] if self._pool is not None else []
    try:
      drain(self._datas[0])
    finally:
      for future in futures:
        future.result()

  def step(self) -> None:
    self._run(self._step_world, np.argsort(-self._cost, kind="stable"))

  def set_state(self, mask: torch.Tensor, qpos: torch.Tensor, qvel: torch.Tensor) -> None:
    """Resets the worlds of `mask` (nworld,) to rows of qpos (nworld, nq) and qvel (nworld, nv).

    As `mj_resetData` followed by setting qpos and qvel: act, ctrl, time and the solver warmstart are zeroed.
    """
    if mask.dtype != torch.bool or tuple(mask.shape) != (self.nworld,):
      raise MyoDexError(f"set_state takes a bool mask of shape ({self.nworld},), got {mask.dtype} of shape {tuple(mask.shape)}")
    selected = np.flatnonzero(mask.numpy())
    # Most steps reset no world; those return before touching the mirrors or the thread pool.
    if selected.size == 0:
      return
    rows = torch.from_numpy(selected)
    self.qpos[rows] = qpos[rows].to(self.qpos.dtype)
    self.qvel[rows] = qvel[rows].to(self.qvel.dtype)
    self.act[rows] = 0.0
    self.ctrl[rows] = 0.0
    self.time[rows] = 0.0
    self._warmstart[selected] = 0.0
    # The kinematics of a few worlds cost less than handing them to the thread pool.
    for w in selected:
      self._kinematics_world(int(w), self._datas[0])

  def forward(self) -> None:
    """Recomputes the kinematics of the current qpos of every world."""
    self._run(self._kinematics_world, np.arange(self.nworld))

  def overflow(self) -> Overflow:
    """The largest contact and constraint counts of one world since the last report (then cleared), and
    MuJoCo's arena warnings.

    MuJoCo C sizes contacts and constraints in each MjData's arena, so nothing overflows a fixed buffer; a full
    arena drops contacts or constraints with a warning instead, which is reported (and cleared) here.
    """
    out = Overflow(ncon_max=int(self._ncon.max()), nefc_max=int(self._nefc.max()))
    self._ncon[:] = 0
    self._nefc[:] = 0
    for warning, what in _ARENA_WARNINGS.items():
      count = sum(d.warning[warning].number for d in self._datas)
      for d in self._datas:
        d.warning[warning].number = 0
      if count:
        out.messages.append(
          f"MuJoCo C's arena filled {count} times and dropped {what}: results are wrong; raise the scene's <size memory=...>"
        )
    for message in out.messages:
      warnings.warn(message, stacklevel=2)
    return out


class GroupedPhysics:
  """MuJoCo Warp over worlds that need different model options, one `WarpPhysics` a group, behind one set of
  tensors (see the module docstring).

  MuJoCo Warp reads options such as `mjDSBL_MULTICCD` once for a whole model, so worlds that need another
  setting step as a model of their own: the same mixed MjModel, their rows of its per-world fields
  (`mixed.world_subset`). `step()` hands each group its rows of `ctrl`, steps the groups (one after another on
  the same stream, or side by side on streams of their own with `PhysicsCfg.concurrent_groups`) and gathers
  their state into the tensors; `set_state` and `forward` go to every group. The tensors are copies of the
  groups' state, not views: write `ctrl` before a step and set the state with `set_state`, as the env does.

  Each group keeps the whole batch's buffer of contacts and broadphase pairs, `nconmax × nworld` slots. In one
  batch the busy worlds borrow the slots the others leave free, and `nconmax` is sized from that total
  (docs/reliability.md): the wineglass's worlds need more than the gpu preset's 64 a world, and a group of
  them alone with `nconmax × its worlds` overflowed its broadphase in training (docs/performance.md).
  """

  def __init__(self, mixed: MixedModel, device: str, groups: dict[str, tuple[np.ndarray, PhysicsCfg, dict]]):
    """`groups` maps each group's name to its worlds, its settings and further `WarpPhysics` arguments (its
    `label` and `njmax_option`); the names key the groups' reports in `overflow().groups`."""
    self.device = device
    self.nworld = mixed.nworld
    self.model_host = mixed.model
    covered = np.sort(np.concatenate([worlds for worlds, _, _ in groups.values()]))
    if not np.array_equal(covered, np.arange(self.nworld)):
      raise MyoDexError(f"the groups' worlds must be each of the {self.nworld} worlds once")
    self.names = tuple(groups)
    # The first group keeps the device's stream; with `concurrent_groups` each other one gets a stream of its own.
    self.groups = [
      WarpPhysics(
        world_subset(mixed, worlds), device, cfg, naconmax=cfg.nconmax * self.nworld, own_stream=k > 0 and cfg.concurrent_groups, **kwargs
      )
      for k, (worlds, cfg, kwargs) in enumerate(groups.values())
    ]
    self._index = [torch.as_tensor(worlds, device=self.groups[0].qpos.device) for worlds, _, _ in groups.values()]
    for name in TENSORS:
      first = getattr(self.groups[0], name)
      setattr(self, name, first.new_empty((self.nworld, *first.shape[1:])))
    self._gather()

  def _gather(self) -> None:
    for group, index in zip(self.groups, self._index):
      for name in TENSORS:
        getattr(self, name).index_copy_(0, index, getattr(group, name))

  def step(self) -> None:
    # Every group's controls first: a copy queued between two launches would wait for the first group's step
    # and hold the second back until it ends.
    for group, index in zip(self.groups, self._index):
      group.ctrl.copy_(self.ctrl.index_select(0, index))
    for group in self.groups:
      group.step()
    self._gather()

  def set_state(self, mask: torch.Tensor, qpos: torch.Tensor, qvel: torch.Tensor) -> None:
    """As `WarpPhysics.set_state`, each group taking its rows of mask (nworld,), qpos and qvel."""
    for group, index in zip(self.groups, self._index):
      group.set_state(mask.index_select(0, index), qpos.index_select(0, index), qvel.index_select(0, index))
    self._gather()

  def forward(self) -> None:
    for group in self.groups:
      group.forward()
    self._gather()

  def overflow(self) -> Overflow:
    """The groups' reports together (contacts and broadphase pairs summed over the groups, the busiest world's
    rows, every message) and each group's own under `groups`.

    Each group's counts are those of its busiest step, so their sum bounds the batch's busiest step from above.
    """
    reports = dict(zip(self.names, (group.overflow() for group in self.groups)))
    return Overflow(
      ncon_max=sum(r.ncon_max for r in reports.values()),
      nefc_max=max(r.nefc_max for r in reports.values()),
      ncollision_max=sum(r.ncollision_max for r in reports.values()),
      overflowed=any(r.overflowed for r in reports.values()),
      messages=[m for r in reports.values() for m in r.messages],
      groups=reports,
    )


# The names of `GroupedPhysics`'s groups in its reports (`Overflow.groups`, `buffers` of `metrics.jsonl`), by
# whether their worlds step with several contacts per convex pair.
GROUP_NAMES = {False: "one_contact", True: "multiccd_objects"}


def make_physics(mixed: MixedModel, device: str, cfg: PhysicsCfg) -> WarpPhysics | MujocoPhysics | GroupedPhysics:
  """The physics backend that `cfg.backend` selects for `device` (see `resolve_backend`).

  On MuJoCo Warp with `multiccd` off, the worlds of `cfg.multiccd_objects` step as a group of their own when the
  batch also holds other objects (`GroupedPhysics`). The worlds with several contacts per pair, those or every
  world with `multiccd` on, get `cfg.multiccd_njmax` constraint rows where it is set.
  """
  backend = resolve_backend(cfg.backend, device)
  if backend == "mujoco":
    return MujocoPhysics(mixed, device, cfg)
  check_multiccd_objects(cfg)
  keep = np.array([cfg.several_contacts(mixed.objects[o]) for o in mixed.world_object], dtype=bool)
  one = dataclasses.replace(cfg, multiccd_objects=(), multiccd_njmax=None)
  if not keep.any():
    return WarpPhysics(mixed, device, one)
  several = dataclasses.replace(one, multiccd=True, njmax=cfg.rows(several=True))
  # Named in overflow messages, so that they say which worlds overflowed and which option sizes their rows.
  kept = {"label": "" if cfg.multiccd else "of " + ", ".join(cfg.multiccd_objects)}
  kept["njmax_option"] = cfg.rows_option(several=True)
  if keep.all():
    return WarpPhysics(mixed, device, several, **kept)
  return GroupedPhysics(
    mixed,
    device,
    {
      GROUP_NAMES[False]: (np.flatnonzero(~keep), one, {"label": "with one contact per pair"}),
      GROUP_NAMES[True]: (np.flatnonzero(keep), several, kept),
    },
  )
