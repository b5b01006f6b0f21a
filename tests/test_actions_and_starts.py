"""Training options of the env: the residual arm action and episodes that start at reference frames.

Expected values come from the reference files and MuJoCo C directly: the arm's reference pose at the end of each
control step, the qpos of a reference frame written as MyoSuite writes it (robot, object slides, Euler hinges).
"""

import math

import numpy as np
import pytest
import torch

from myodex_warp.envs.config import EnvCfg
from myodex_warp.envs.myodex_env import NU, MyoDexEnv
from myodex_warp.errors import MyoDexError
from myodex_warp.mdp.actions import ActionCfg
from myodex_warp.mdp.terminations import TerminationCfg
from myodex_warp.sim.physics import PhysicsCfg
from myodex_warp.sim.scene import load_task
from myodex_warp.tasks.reference import quat2euler
from myodex_warp.training.runner import env_cfg_from_infos

TASKS = ("airplane-pass1", "cup-drink1")


def make_env(num_envs=4, **overrides) -> MyoDexEnv:
  return MyoDexEnv(EnvCfg(tasks=TASKS, num_envs=num_envs, physics=PhysicsCfg(backend="mujoco", nthread=2), **overrides))


def pregrasp_frame_of(reference) -> int:
  """The one reference frame whose robot pose is the pre-grasp's, found in the file's arrays."""
  (frame,) = np.flatnonzero(np.all(reference.robot == reference.robot_init, axis=1))
  return int(frame)


def test_the_pregrasp_is_a_frame_of_the_reference_after_the_hands_approach():
  # Frames counted in the reference files; in them the lunate is 29-34 cm from the object at frame 0.
  for name, frame in (("airplane-pass1", 8), ("cup-drink1", 8), ("hammer-use1", 11), ("stamp-stamp1", 6), ("airplane-fly1", 13)):
    scene = load_task(name)
    assert pregrasp_frame_of(scene.reference) == frame == scene.pregrasp_frame
    np.testing.assert_array_equal(scene.reference.object[frame], scene.reference.object_init)


@pytest.mark.parametrize("action", [0.0, 1.0, -0.5])
def test_residual_arm_targets_the_reference_arm_pose_plus_the_scaled_action(action):
  # No early ends: all muscles at full knock the cup over within the 12 steps.
  no_end = TerminationCfg(object_fail=math.inf, hand_fail=0.0)
  env = make_env(actions=ActionCfg(arm="residual", arm_scale=0.1), terminations=no_end)
  refs = [load_task(env.task_names[t]).reference for t in env.world_task_np]
  first = [pregrasp_frame_of(r) for r in refs]
  assert first == [8, 8, 8, 8]
  for k in range(12):
    result = env.step(torch.full((env.num_envs, NU), action))
    assert not (result.terminated | result.time_out).any()
    # Step k + 1 ends at reference frame k + 1 (every reference here is longer than 13 frames); before the
    # pre-grasp's frame, the arm's target is the pre-grasp's pose (that frame's).
    expected = np.stack([r.robot[max(k + 1, f), :6] for r, f in zip(refs, first)]) + 0.1 * action
    np.testing.assert_allclose(env.physics.ctrl.numpy()[:, :6], expected, atol=1e-6)
    # The muscles map as MyoSuite's.
    np.testing.assert_allclose(env.physics.ctrl.numpy()[:, 6:], 1.0 / (1.0 + np.exp(-5.0 * (action - 0.5))), rtol=1e-6)


def reference_qpos_of(scene, frame: int) -> np.ndarray:
  ref = scene.reference
  qpos = scene.model.qpos0.copy()
  qpos[:29] = ref.robot[frame]
  qpos[29:32] = ref.object[frame, :3]
  qpos[32:35] = quat2euler(ref.object[frame, 3:])
  return qpos


def test_reference_starts_pose_hand_and_object_at_the_frame_of_the_clock():
  env = make_env(num_envs=64, reference_starts=0.5, seed=3)
  scenes = {n: load_task(n) for n in env.task_names}
  qpos, step = env.physics.qpos.numpy(), env.step_count.numpy()
  at_frame = 0
  for w, t in enumerate(env.world_task_np):
    scene = scenes[env.task_names[t]]
    if step[w] == 0 and np.array_equal(qpos[w], scene.qpos_init):
      continue
    at_frame += 1
    # From the pre-grasp's frame on: the frames before it are the hand's approach.
    assert pregrasp_frame_of(scene.reference) <= step[w] < min(scene.reference.nframe, 75) - 1
    np.testing.assert_allclose(qpos[w], reference_qpos_of(scene, step[w]), atol=1e-12)
    np.testing.assert_array_equal(env.physics.qvel.numpy()[w], 0.0)
  # Half of 64 worlds, within four standard deviations of a binomial count.
  assert 16 <= at_frame <= 48
  # Their observations are of their own state and clock: the time encoding's first sine, period 0.25 s.
  sine = env.obs["policy"][:, -90 - 8].numpy()
  np.testing.assert_allclose(sine, np.sin(2 * np.pi * step * 0.02 / 0.25), atol=1e-5)


def test_only_episodes_from_the_pregrasp_count_in_the_metrics():
  """Every reset at a reference frame: no episode enters the metrics. None: every episode does."""
  for share, counted in ((1.0, 0), (0.0, 8)):
    env = make_env(num_envs=8, reference_starts=share, episode_length=3)
    for _ in range(3):
      env.step(torch.zeros(env.num_envs, NU))
    metrics = env.pop_metrics()
    assert sum(row["episodes"] for row in metrics.values()) == counted


def test_a_checkpoints_env_starts_and_ends_its_episodes_as_the_task_does():
  """Reference starts and the early-end thresholds are training's options; the action mapping is the policy's."""
  trained = {"reference_starts": 0.7, "actions": {"arm": "residual", "arm_scale": 0.2}, "terminations": {"object_fail": math.inf, "hand_fail": 0.0}}
  cfg = env_cfg_from_infos({"env": {"tasks": list(TASKS), "targets": "reachable", **trained}}, num_envs=2)
  assert cfg.reference_starts == 0.0 and cfg.actions == ActionCfg(arm="residual", arm_scale=0.2)
  # MyoSuite's TrackEnv: the object 0.25 m from its target or from the lunate (SPEC §3).
  assert (cfg.terminations.object_fail, cfg.terminations.hand_fail) == (0.25, 0.25)
  # TCDM's ObjectMimic: ‖COM − target‖² ≥ 0.25², no hand test.
  adroit = {"tasks": ["adroit/airplane-fly1"], "targets": "tcdm", "terminations": {"object_fail": 0.5, "hand_fail": 0.3}}
  cfg = env_cfg_from_infos({"env": adroit}, num_envs=2)
  assert (cfg.terminations.object_fail, cfg.terminations.hand_fail) == (0.25, 0.0)


def test_bad_training_options_are_refused_naming_the_value():
  with pytest.raises(MyoDexError, match=r"unknown arm action mode 'relative'; accepted: absolute, residual"):
    make_env(actions=ActionCfg(arm="relative"))
  with pytest.raises(MyoDexError, match=r"reference_starts is 1.5; give the fraction of resets in \[0, 1\]"):
    make_env(reference_starts=1.5)
