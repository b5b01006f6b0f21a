"""What a planner that knows the future reaches on a MyoDM task: an upper-bound probe for what PPO can learn.

Model-predictive path integral control (MPPI) on MuJoCo C, from the pre-grasp, in the policy's own action space
(45 values in [-1, 1], MyoSuite's mapping: a sigmoid for the muscles, the raw value for the arm's servos). At every
control step it samples `--samples` action sequences of `--horizon` control steps around its plan, simulates each
from the true state with `mujoco.rollout`, weighs them by the exponentiated negative cost and applies the first
action of the weighted plan. The cost of a step is minus MyoSuite's reward under `reachable` targets
(`exp(-50 (|dp| + 0.1 theta / pi)) + exp(-40 |p_obj - p_lunate|) + lifted`) plus `--shaping` x |dp|, which still
slopes where the reward's kernels are flat; a step that fails MyoSuite's tests (0.25 m) costs `--fail-cost` and
ends the sequence. The episode is then scored as `myodex eval` scores one: S (steps within 1 cm, a step after an
early end a failure), E, O over the 75 steps.

A planner with the simulator in the loop is not a policy, but if it cannot keep the object within 1 cm of its
targets, no policy of the same action space will: the score bounds what the task as defined leaves to learn.

    python scripts/mppi_oracle.py --tasks hammer-use1
    python scripts/mppi_oracle.py --tasks hammer-use1 --no-skin-mass --servo-gain 100
"""

from __future__ import annotations

import argparse
import json
import time

import mujoco
import numpy as np
import torch
from mujoco import rollout

from myodex_warp.files import atomic_write_text
from myodex_warp.mdp.actions import actions_to_ctrl, muscle_actuators
from myodex_warp.sim.mount import MountCfg
from myodex_warp.sim.physics import PhysicsCfg
from myodex_warp.sim.robots import MYOHAND
from myodex_warp.sim.scene import load_task
from myodex_warp.tasks import registry


EPISODE = 75
SUCCESS = 0.01
FAIL = 0.25
STATE = mujoco.mjtState.mjSTATE_FULLPHYSICS


class Scorer:
  """The per-step terms of one task from full-physics states (..., nstate): target errors, reward, tests."""

  def __init__(self, scene) -> None:
    self.model = scene.model
    self.data = mujoco.MjData(self.model)
    self.obj = scene.object_body
    self.wrist = scene.wrist_body
    self.targets = scene.object_targets("reachable")
    self.lift_z = scene.lift_z

  def terms(self, states: np.ndarray, steps: np.ndarray) -> dict[str, np.ndarray]:
    """`states` (n, nstate) reached at the end of control steps `steps` (n,) (1-based: the frame they are
    compared with)."""
    n = len(states)
    obj = np.empty((n, 3))
    quat = np.empty((n, 4))
    wrist = np.empty((n, 3))
    for i, state in enumerate(states):
      mujoco.mj_setState(self.model, self.data, state, STATE)
      mujoco.mj_kinematics(self.model, self.data)
      obj[i] = self.data.xipos[self.obj]
      wrist[i] = self.data.xipos[self.wrist]
      mujoco.mju_mat2Quat(quat[i], self.data.ximat[self.obj])
    target = self.targets[np.minimum(steps, len(self.targets) - 1)]
    pos_err = np.linalg.norm(obj - target[:, :3], axis=-1)
    rot_err = 2.0 * np.arccos(np.clip(np.abs(np.sum(quat * target[:, 3:], -1)), 0.0, 1.0))
    palm = np.linalg.norm(obj - wrist, axis=-1)
    lifted = (target[:, 2] >= self.lift_z) & (obj[:, 2] >= self.lift_z)
    reward = np.exp(-50.0 * (pos_err + 0.1 * rot_err / np.pi)) + np.exp(-40.0 * palm) + lifted
    return {"pos_err": pos_err, "rot_err": rot_err, "reward": reward, "failed": (pos_err >= FAIL) | (palm >= FAIL)}

  def control_step(self, data: mujoco.MjData, ctrl: np.ndarray, step: int) -> tuple[float, float, bool]:
    """Applies `ctrl` (nu,) to `data` for one control step, the step'th (1-based) of the episode; the object's
    position and orientation errors after it, and whether it failed MyoSuite's tests."""
    data.ctrl[:] = ctrl
    for _ in range(PhysicsCfg().nsubstep):
      mujoco.mj_step(self.model, data)
    state = np.empty(mujoco.mj_stateSize(self.model, STATE))
    mujoco.mj_getState(self.model, data, state, STATE)
    terms = self.terms(state[None], np.array([step]))
    return float(terms["pos_err"][0]), float(terms["rot_err"][0]), bool(terms["failed"][0])


def episode_scores(pos_errs: list[float], rot_errs: list[float], failed: bool) -> dict:
  """S, E, O of one episode as `myodex eval` scores it, from the object's errors at each step it lasted: S counts
  the steps within 1 cm out of all 75, so a step after an early end is a failure."""
  pos = np.array(pos_errs)
  return {
    "S": float(np.sum(pos < SUCCESS) / EPISODE),
    "E": float(pos.mean()),
    "O": float(np.mean(rot_errs)),
    "steps": len(pos_errs),
    "ended_early": failed,
    "pos_err": [round(p, 4) for p in pos_errs],
  }


def plan_episode(task: registry.TaskSpec, args: argparse.Namespace, seed: int) -> dict:
  """One MPPI episode of `task`; its S, E, O and the seconds it took."""
  rng = np.random.default_rng(seed)
  scene = load_task(task, mount=MountCfg(skin_mass=not args.no_skin_mass, servo_gain=args.servo_gain))
  model = scene.model
  scorer = Scorer(scene)
  nsub = PhysicsCfg().nsubstep
  muscle = muscle_actuators(model)
  narm = MYOHAND.narm
  data = mujoco.MjData(model)
  data.qpos[:] = scene.qpos_init
  mujoco.mj_forward(model, data)
  datas = [mujoco.MjData(model) for _ in range(args.threads)]
  # The plan starts with the muscles at `--muscle-start` (0 is where an untrained policy's mean starts: control
  # 0.076) and the arm at the reference's pose of each step from the pre-grasp's frame on, as the residual arm's.
  arm_reference = scene.reference_qpos[:, :narm]

  def arm_at(step: int) -> np.ndarray:
    return arm_reference[min(max(step, scene.pregrasp_frame), len(arm_reference) - 1)]

  def controls(actions: np.ndarray) -> np.ndarray:
    # The policy's own mapping (mdp/actions.py), in float64 as the planner samples.
    return actions_to_ctrl(torch.from_numpy(actions), torch.from_numpy(muscle)).numpy()

  plan = np.full((args.horizon, model.nu), args.muscle_start)
  for h in range(args.horizon):
    plan[h, :narm] = arm_at(h + 1)
  sigma = np.where(np.arange(model.nu) < narm, args.arm_noise, args.muscle_noise)
  state0 = np.empty(mujoco.mj_stateSize(model, STATE))
  pos_errs, rot_errs, start = [], [], time.perf_counter()
  failed = False
  for t in range(EPISODE):
    mujoco.mj_getState(model, data, state0, STATE)
    steps = t + 1 + np.arange(args.horizon)
    for _ in range(args.iterations):
      noise = rng.normal(size=(args.samples, args.horizon, model.nu)) * sigma
      noise[0] = 0.0
      actions = np.clip(plan[None] + noise, -1.0, 1.0)
      sequences = np.repeat(controls(actions), nsub, axis=1)
      states, _ = rollout.rollout(model, datas, np.tile(state0, (args.samples, 1)), sequences)
      ends = states[:, nsub - 1 :: nsub]  # (samples, horizon, nstate): the state at each control step's end
      terms = scorer.terms(ends.reshape(-1, ends.shape[-1]), np.tile(steps, args.samples))
      step_cost = -terms["reward"] + args.shaping * terms["pos_err"]
      step_cost = step_cost.reshape(args.samples, args.horizon)
      fail = terms["failed"].reshape(args.samples, args.horizon)
      alive = np.cumprod(~fail, axis=1)
      # A sequence is charged up to and including its first failing step, which costs the failure.
      charged = np.concatenate([np.ones((args.samples, 1)), alive[:, :-1]], axis=1)
      cost = np.sum(charged * np.where(fail, args.fail_cost, step_cost), axis=1)
      weights = np.exp(-(cost - cost.min()) / args.temperature)
      weights /= weights.sum()
      plan = np.clip(plan + np.einsum("s,shu->hu", weights, actions - plan[None]), -1.0, 1.0)
    pos_err, rot_err, failed = scorer.control_step(data, controls(plan[0]), t + 1)
    pos_errs.append(pos_err)
    rot_errs.append(rot_err)
    if failed:
      break
    # Shift the plan by one step; the new last step keeps the muscles and takes the reference's arm pose.
    plan = np.concatenate([plan[1:], plan[-1:]], axis=0)
    plan[-1, :narm] = arm_at(t + 1 + args.horizon)
  return {**episode_scores(pos_errs, rot_errs, failed), "seconds": time.perf_counter() - start}


def main() -> None:
  parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
  parser.add_argument("--tasks", nargs="*", default=["hammer-use1"])
  parser.add_argument("--episodes", type=int, default=1, help="episodes a task, each with its own noise seed")
  parser.add_argument("--samples", type=int, default=32, help="action sequences sampled per iteration")
  parser.add_argument("--horizon", type=int, default=10, help="control steps each sequence looks ahead")
  parser.add_argument("--iterations", type=int, default=1, help="MPPI updates of the plan per control step")
  parser.add_argument("--muscle-noise", type=float, default=0.5, help="std of the muscles' action noise")
  parser.add_argument("--muscle-start", type=float, default=0.0, help="the muscles' action in the first plan")
  parser.add_argument("--arm-noise", type=float, default=0.05, help="std of the arm's action noise (m, rad)")
  parser.add_argument("--temperature", type=float, default=0.5, help="MPPI's lambda, in units of cost")
  parser.add_argument("--shaping", type=float, default=5.0, help="cost per metre of object error added to -reward")
  parser.add_argument("--fail-cost", type=float, default=20.0, help="cost of the step that fails MyoSuite's tests")
  parser.add_argument("--no-skin-mass", action="store_true", help="the mount's hidden skin mesh massless (sim/mount.py)")
  parser.add_argument("--servo-gain", type=float, default=1.0, help="the mount's servos this many times as stiff")
  parser.add_argument("--threads", type=int, default=2)
  parser.add_argument("--json", default="")
  args = parser.parse_args()
  rows = {}
  print(f"{'task':22s} {'S':>6s} {'E (mm)':>7s} {'O (rad)':>8s} {'steps':>6s} {'s':>6s}")
  for task in registry.resolve(tuple(args.tasks)):
    episodes = [plan_episode(task, args, seed) for seed in range(args.episodes)]
    rows[task.name] = episodes
    for e in episodes:
      print(f"{task.name:22s} {e['S']:6.3f} {1e3 * e['E']:7.1f} {e['O']:8.2f} {e['steps']:6d} {e['seconds']:6.0f}")
  if args.json:
    atomic_write_text(args.json, json.dumps({"args": vars(args), "tasks": rows}, indent=1))


if __name__ == "__main__":
  main()
