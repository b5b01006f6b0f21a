"""Whether the reference's own hand carries the object: muscles driven to follow the reference's joint angles.

A MyoDM reference holds the hand's posture at every frame as well as the object's. This probe drives the
MyoHand along it with no learning at all, as computed muscle control does in biomechanics: at every control
step it asks each hand joint for the torque of a PD law toward the reference's next frame (`--kp` N m/rad,
`--kd` N m s/rad) plus what holds the hand against gravity and the passive forces (`qfrc_bias - qfrc_passive`),
and finds the activations in [0, 1] whose muscle forces at the current fibre lengths and
velocities make those torques (bounded least squares on `actuator_moment`, with `--effort` x |act|^2 beside
it). The arm's servos take the reference's arm pose, as the residual arm's base does. Where the reference's
fingers reach into the object the PD law presses on it, which is how a follower of a kinematic grasp squeezes.

The muscles' controls stay within what the policy's sigmoid reaches (mdp/actions.py: 0.00055 to 0.924), so
every step is one a policy could take. The episode is scored as `myodex eval` scores one: S (steps within
1 cm, a step after an early end a failure), E, O over the 75 steps, targets `reachable`.

    python scripts/reference_tracking.py --tasks hammer-use1 --no-skin-mass --servo-gain 100
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import mujoco
import numpy as np
import torch
from scipy.optimize import lsq_linear

from myodex_warp.files import atomic_write_text
from myodex_warp.mdp.actions import actions_to_ctrl, muscle_actuators
from myodex_warp.sim.mount import MountCfg
from myodex_warp.sim.physics import PhysicsCfg
from myodex_warp.sim.robots import MYOHAND
from myodex_warp.sim.scene import load_task
from myodex_warp.tasks import registry

sys.path.insert(0, str(Path(__file__).resolve().parent))
from mppi_oracle import EPISODE, Scorer, episode_scores  # noqa: E402

# The muscle controls a policy reaches: its mapping of the actions -1 and 1.
CTRL_LO, CTRL_HI = actions_to_ctrl(torch.tensor([-1.0, 1.0], dtype=torch.float64), torch.tensor(True)).tolist()


def muscle_force_affine(model: mujoco.MjModel, data: mujoco.MjData) -> tuple[np.ndarray, np.ndarray]:
  """(gain, bias), each (nu,): actuator_force = gain * act + bias at the current lengths and velocities.

  A muscle's force is affine in its activation at fixed fibre length and velocity, so two evaluations of
  `mj_fwdActuation`, at act 0 and act 1, give both terms; `act` and `actuator_force` are restored after."""
  act, force = data.act.copy(), data.actuator_force.copy()
  data.act[:] = 0.0
  mujoco.mj_fwdActuation(model, data)
  bias = data.actuator_force.copy()
  data.act[:] = 1.0
  mujoco.mj_fwdActuation(model, data)
  gain = data.actuator_force - bias
  data.act[:] = act
  data.actuator_force[:] = force
  return gain, bias


def track_episode(task: registry.TaskSpec, args: argparse.Namespace) -> dict:
  """One episode of `task` with the muscles following the reference's hand: its S, E, O and the hand's mean
  joint error (rad) against the reference's postures within the joint ranges, and how far (rad) the reference's
  postures from the pre-grasp's frame on lie beyond those ranges: the largest and the mean over joints and frames."""
  scene = load_task(task, mount=MountCfg(skin_mass=not args.no_skin_mass, servo_gain=args.servo_gain))
  model = scene.model
  scorer = Scorer(scene)
  nsub = PhysicsCfg().nsubstep
  dt = nsub * model.opt.timestep
  muscles = np.flatnonzero(muscle_actuators(model))
  narm = MYOHAND.narm
  hand = np.arange(narm, MYOHAND.nrobot)
  # The retargeted references bend some fingers up to 1.5 rad beyond the MyoHand's joint ranges (the little
  # finger's abduction most); the PD law aims at the nearest posture the joints allow.
  lo, hi = model.jnt_range[hand].T
  reference = scene.reference_qpos.copy()
  postures = reference[scene.pregrasp_frame :, hand]
  beyond = np.maximum(lo - postures, 0.0) + np.maximum(postures - hi, 0.0)
  reference[:, hand] = np.clip(reference[:, hand], lo, hi)
  last = len(reference) - 1
  data = mujoco.MjData(model)
  data.qpos[:] = scene.qpos_init
  mujoco.mj_forward(model, data)
  moment = np.zeros((model.nu, model.nv))

  def frame(step: int) -> int:
    # Before the pre-grasp's frame the reference is the hand's approach, which the episode never shows.
    return min(max(step, scene.pregrasp_frame), last)

  pos_errs, rot_errs, hand_errs, start = [], [], [], time.perf_counter()
  failed = False
  for t in range(EPISODE):
    k = frame(t + 1)
    q_ref = reference[k, hand]
    qvel_ref = (reference[k, hand] - reference[frame(t), hand]) / dt
    pd = args.kp * (q_ref - data.qpos[hand]) + args.kd * (qvel_ref - data.qvel[hand])
    torque = pd + (data.qfrc_bias - data.qfrc_passive)[hand]
    mujoco.mju_sparse2dense(moment, data.actuator_moment, data.moment_rownnz, data.moment_rowadr, data.moment_colind)
    gain, bias = muscle_force_affine(model, data)
    lever = moment[muscles][:, hand].T  # (nhand, nmuscle): joint torque per unit muscle force
    a = lever * gain[muscles][None]
    b = torque - lever @ bias[muscles]
    reg = np.sqrt(args.effort) * np.eye(len(muscles))
    act = lsq_linear(np.vstack([a, reg]), np.concatenate([b, np.zeros(len(muscles))]), bounds=(0.0, 1.0)).x
    ctrl = np.empty(model.nu)
    ctrl[:narm] = reference[k, :narm]
    ctrl[muscles] = np.clip(act, CTRL_LO, CTRL_HI)
    pos_err, rot_err, failed = scorer.control_step(data, ctrl, t + 1)
    pos_errs.append(pos_err)
    rot_errs.append(rot_err)
    hand_errs.append(float(np.abs(data.qpos[hand] - q_ref).mean()))
    if failed:
      break
  return {
    **episode_scores(pos_errs, rot_errs, failed),
    "hand_err": float(np.mean(hand_errs)),
    "beyond_range_max": float(beyond.max()),
    "beyond_range_mean": float(beyond.mean()),
    "seconds": time.perf_counter() - start,
  }


def main() -> None:
  parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
  parser.add_argument("--tasks", nargs="*", default=["hammer-use1"])
  parser.add_argument("--kp", type=float, default=2.0, help="PD stiffness of the hand joints (N m/rad)")
  parser.add_argument("--kd", type=float, default=0.05, help="PD damping of the hand joints (N m s/rad)")
  parser.add_argument("--effort", type=float, default=1e-4, help="weight of |act|^2 beside the torque residual")
  parser.add_argument("--no-skin-mass", action="store_true", help="the mount's hidden skin mesh massless (sim/mount.py)")
  parser.add_argument("--servo-gain", type=float, default=1.0, help="the mount's servos this many times as stiff")
  parser.add_argument("--json", default="")
  args = parser.parse_args()
  rows = {}
  print(f"{'task':22s} {'S':>6s} {'E (mm)':>7s} {'O (rad)':>8s} {'steps':>6s} {'hand (rad)':>10s} {'beyond range max/mean (rad)':>28s}")
  for task in registry.resolve(tuple(args.tasks)):
    e = track_episode(task, args)
    rows[task.name] = e
    print(f"{task.name:22s} {e['S']:6.3f} {1e3 * e['E']:7.1f} {e['O']:8.2f} {e['steps']:6d} {e['hand_err']:10.3f} {e['beyond_range_max']:19.2f} / {e['beyond_range_mean']:.3f}")
  if args.json:
    atomic_write_text(args.json, json.dumps({"args": vars(args), "tasks": rows}, indent=1))


if __name__ == "__main__":
  main()
