"""The CPU probes of scripts/ (the MPPI planner, the reference follower): their scoring and muscle model against
hand-computed values and MuJoCo C itself."""

import sys
from pathlib import Path

import mujoco
import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "scripts"))

import mppi_oracle  # noqa: E402
import reference_tracking  # noqa: E402

from myodex_warp.sim.physics import PhysicsCfg  # noqa: E402
from myodex_warp.sim.scene import load_task  # noqa: E402


def test_episode_scores_count_every_step_after_an_early_end_as_a_failure():
  # Three steps, two within 1 cm, then the episode ended: S is 2 of the 75 steps, E and O the means of the three.
  scores = mppi_oracle.episode_scores([0.005, 0.02, 0.009], [0.1, 0.2, 0.3], failed=True)
  assert scores["S"] == pytest.approx(2 / 75)
  assert scores["E"] == pytest.approx(0.034 / 3)
  assert scores["O"] == pytest.approx(0.2)
  assert (scores["steps"], scores["ended_early"]) == (3, True)


def test_muscle_force_is_affine_in_activation_as_mujoco_computes_it():
  scene = load_task("hammer-use1")
  model, data = scene.model, mujoco.MjData(scene.model)
  data.qpos[:] = scene.qpos_init
  data.qvel[:] = np.random.default_rng(0).normal(scale=0.5, size=model.nv)
  mujoco.mj_forward(model, data)
  gain, bias = reference_tracking.muscle_force_affine(model, data)
  act = np.random.default_rng(1).uniform(size=model.na)
  data.act[:] = act
  mujoco.mj_fwdActuation(model, data)
  muscles = model.actuator_dyntype == mujoco.mjtDyn.mjDYN_MUSCLE
  np.testing.assert_allclose(gain[muscles] * act + bias[muscles], data.actuator_force[muscles], rtol=1e-9, atol=1e-9)
  # Muscles pull: more activation, more (negative) force, and a passive force only where a fibre is stretched.
  assert np.all(gain[muscles] < 0) and np.all(bias[muscles] <= 0)


def test_control_step_scores_the_state_mujoco_reaches():
  scene = load_task("cup-drink1")
  model, data = scene.model, mujoco.MjData(scene.model)
  data.qpos[:] = scene.qpos_init
  mujoco.mj_forward(model, data)
  scorer = mppi_oracle.Scorer(scene)
  ctrl = np.zeros(model.nu)
  ctrl[:6] = scene.qpos_init[:6]
  pos_err, rot_err, failed = scorer.control_step(data, ctrl, 1)
  # The same physics steps by hand, then the object's error against the first reachable target.
  check = mujoco.MjData(model)
  check.qpos[:] = scene.qpos_init
  mujoco.mj_forward(model, check)
  check.ctrl[:] = ctrl
  for _ in range(PhysicsCfg().nsubstep):
    mujoco.mj_step(model, check)
  mujoco.mj_kinematics(model, check)
  target = scene.object_targets("reachable")[1]
  assert pos_err == pytest.approx(np.linalg.norm(check.xipos[scene.object_body] - target[:3]), abs=1e-12)
  assert rot_err >= 0.0 and not failed
