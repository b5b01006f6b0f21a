"""The contacts and constraint rows that each task's reference grasps need, and whether MuJoCo Warp's buffers
hold them.

A policy that tracks its reference holds the hand where the reference holds it, around the object, so the
reference's frames show how many contacts and constraint rows a well-trained policy's worlds will need: for
every frame, the hand at its target qpos and the object at its target pose, `mj_forward` of MuJoCo C under the
contact model the worlds step with. The motion-capture poses may press the hand a little into the object, so
these counts err on the high side of what a physical grasp reaches. Early in training a policy touches far
less, so buffers too small for the grasps overflow only once it has learned them, late in a run; training
checks them before its first iteration instead (`short_buffers`).

TCDM's trajectories hold no pose of the hand, so an Adroit task counts its start state alone, PGDM's pre-grasp
(the hand at the object): a lower bound of what its grasps need.
"""

from __future__ import annotations

import copy
import math
import os
from collections.abc import Sequence
from concurrent.futures import ThreadPoolExecutor

import mujoco
import numpy as np

from myodex_warp.sim.mixed import set_options
from myodex_warp.sim.physics import PhysicsCfg
from myodex_warp.sim.scene import TaskScene


def reference_counts(scene: TaskScene, multiccd: bool, ccd_iterations: int | None) -> dict:
  """The most contacts and constraint rows over the frames of the reference of `scene` (its start state where the
  reference holds no hand pose), and the frame of the most rows."""
  # A copy keeps the scene's model as MyoSuite defines it.
  model = copy.copy(scene.model)
  set_options(model, ccd_iterations, multiccd)
  data = mujoco.MjData(model)
  ncon, nefc = [], []
  for qpos in scene.reference_qpos if scene.reference_qpos is not None else scene.qpos_init[None]:
    data.qpos[:] = qpos
    mujoco.mj_forward(model, data)
    ncon.append(data.ncon)
    nefc.append(data.nefc)
  return {"ncon_max": max(ncon), "nefc_max": max(nefc), "frame": int(np.argmax(nefc))}


def short_buffers(scenes: Sequence[TaskScene], world_task: np.ndarray, cfg: PhysicsCfg) -> list[str]:
  """What the reference grasps of a batch need beyond MuJoCo Warp's buffers under `cfg`, one message a buffer.

  `world_task` (nworld,) gives each world's index into `scenes`; a task without worlds is left out. Each
  task's grasps are counted under the contact model `cfg` gives its object, against the constraint rows its
  worlds get (`cfg.rows`). The worlds share their contact slots, `cfg.nconmax` a world, so the contacts are
  checked as the batch's mean a world. MuJoCo Warp's broadphase pairs take slots of the same size, and MuJoCo
  C does not count them; training's reports do (`buffers` of `metrics.jsonl`). An empty list: the buffers hold
  every grasp's rows and contacts.
  """
  used = [int(t) for t in np.unique(world_task)]
  several = {t: cfg.several_contacts(scenes[t].task.object) for t in used}
  # MuJoCo C's calls release the GIL, so the tasks count side by side.
  with ThreadPoolExecutor(min(len(used), os.cpu_count() or 1)) as pool:
    counts = dict(zip(used, pool.map(lambda t: reference_counts(scenes[t], several[t], cfg.ccd_iterations), used)))
  messages = []
  for t in used:
    scene, multiccd, count = scenes[t], several[t], counts[t]
    rows = cfg.rows(multiccd)
    if count["nefc_max"] > rows:
      option = cfg.rows_option(multiccd)
      messages.append(
        f"the reference grasps of {scene.name} need {count['nefc_max']} constraint rows a world with "
        f"{'several contacts' if multiccd else 'one contact'} per pair, more than the {rows} that physics.{option} "
        f"gives its worlds; a policy that learns them will overflow: raise --env.physics.{option} to at least "
        f"{count['nefc_max']} (myodex buffers counts them)"
      )
  contacts = float(np.mean([counts[t]["ncon_max"] for t in world_task]))
  if contacts > cfg.nconmax:
    messages.append(
      f"the reference grasps of the batch need {contacts:.1f} contacts a world on average, more than the "
      f"{cfg.nconmax} slots a world of physics.nconmax, which the worlds share; a policy that learns them will "
      f"overflow: raise --env.physics.nconmax to at least {math.ceil(contacts)} (myodex buffers counts them)"
    )
  return messages
