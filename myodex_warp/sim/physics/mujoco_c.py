"""`MujocoPhysics`: MuJoCo C on every CPU core, 10-20 times faster than MuJoCo Warp on Warp's CPU device
(SPEC §6).

Each world steps its own object's single-object model; the tensors of `interface.TENSORS` are zero-copy views
of float64 numpy arrays that are the state, copied into a thread's MjData before a step and back after it.
"""

from __future__ import annotations

import os
import time
import warnings
from concurrent.futures import ThreadPoolExecutor

import mujoco
import numpy as np
import torch

from myodex_warp.errors import MyoDexError
from myodex_warp.sim.mixed import MixedModel, world_models
from myodex_warp.sim.physics.config import PhysicsCfg, check_multiccd_objects, resolve_backend
from myodex_warp.sim.physics.interface import Overflow

# MjData fields a world's state lives in between steps: read into an MjData before a step, written back after.
_STATE_FIELDS = ("qpos", "qvel", "act", "ctrl", "qacc_warmstart")
# Fields only written back: what the task terms and tests read of the last step.
_RESULT_FIELDS = ("actuator_force", "ten_length", "xipos", "ximat")
_ARENA_WARNINGS = {mujoco.mjtWarning.mjWARN_CONTACTFULL: "contacts", mujoco.mjtWarning.mjWARN_CNSTRFULL: "constraints"}


class MujocoPhysics:
  """MuJoCo C on every CPU core over the worlds of a mixed model, exposing the tensors of `sim/physics/interface.py`.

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
    self._bias_dofs = mixed.bias_dofs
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
      for k in range(self.cfg.nsubstep):
        if k == 0 and self._bias_dofs:
          # The robot's bias force of the control step's starting state, held for all its physics steps
          # (`MixedModel.bias_dofs`): mj_step1 computes it, and mj_step1 then mj_step2 is mj_step.
          mujoco.mj_step1(m, d)
          d.qfrc_applied[: self._bias_dofs] = d.qfrc_bias[: self._bias_dofs]
          mujoco.mj_step2(m, d)
        else:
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
