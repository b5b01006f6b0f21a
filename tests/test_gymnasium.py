"""The Gymnasium vector environment: registration, Gymnasium's own checks, and steps equal to MyoDexEnv's.

Physics runs on the MuJoCo C backend with a few worlds. The wrapper's step is compared with a MyoDexEnv of the
same configuration stepped with the same actions; the final observation, the episode's return, length, success,
error and orientation are recomputed here from the MyoDexEnv's recorded states with NumPy.
"""

import subprocess
import sys
import warnings

import gymnasium
import numpy as np
import pytest
import torch
from gymnasium.utils.env_checker import check_space_limit, data_equivalence
from gymnasium.utils.passive_env_checker import check_action_space, check_obs, check_observation_space
from gymnasium.vector import AutoresetMode

import myodex_warp.gym
from myodex_warp.envs.config import EnvCfg
from myodex_warp.envs.gymnasium import MyoDexVectorEnv, NumpyArrays, vector_env_cfg
from myodex_warp.envs.myodex_env import NU, MyoDexEnv
from myodex_warp.errors import MyoDexError
from myodex_warp.mdp.terminations import TerminationCfg
from myodex_warp.sim.physics import PhysicsCfg
from myodex_warp.tasks import registry

PHYSICS = PhysicsCfg(backend="mujoco", nthread=2)
NWORLD = 3


def make_vec(env_id="myodex/cup-drink1", **kwargs):
  return gymnasium.make_vec(env_id, num_envs=NWORLD, physics=PHYSICS, **kwargs)


def test_every_task_and_split_is_registered_without_torch():
  ids = myodex_warp.gym.env_ids()
  assert len(ids) == 2 * len(registry.all_tasks()) + len(registry.split_names()) == len(set(ids))
  for env_id in ("myodex/MyoHandAirplaneFly-v0", "myodex/airplane-fly1", "myodex/pretrain14", "myodex/all90"):
    assert env_id in gymnasium.registry
    assert gymnasium.spec(env_id).max_episode_steps == EnvCfg().episode_length
  assert gymnasium.spec("myodex/MyoHandAirplaneFly-v0").kwargs == {"task": "MyoHandAirplaneFly-v0"}
  with pytest.raises(MyoDexError, match="make_vec"):
    gymnasium.make("myodex/cup-drink1")
  # Registering is cheap: a script that only registers never loads torch or the physics.
  code = "import sys, myodex_warp.gym; assert 'torch' not in sys.modules and 'warp' not in sys.modules"
  subprocess.run([sys.executable, "-c", code], check=True)


def test_spaces_and_gymnasium_checks():
  envs = make_vec(obs="myosuite", arrays="numpy")
  assert isinstance(envs, NumpyArrays)
  assert envs.metadata["autoreset_mode"] == AutoresetMode.SAME_STEP
  single_obs, single_act = envs.single_observation_space, envs.single_action_space
  assert single_obs.shape == (142,) and single_obs.dtype == np.float32
  assert np.all(single_obs.low == -np.inf) and np.all(single_obs.high == np.inf)
  assert single_act.shape == (NU,) and single_act.dtype == np.float32
  assert np.all(single_act.low == -1.0) and np.all(single_act.high == 1.0)
  assert envs.observation_space.shape == (NWORLD, 142) and envs.action_space.shape == (NWORLD, NU)
  with warnings.catch_warnings():
    # Every Gymnasium warning is an error here, except check_space_limit's on unbounded observations, which
    # describe the real (unbounded) values.
    warnings.simplefilter("error")
    check_observation_space(single_obs)
    check_action_space(single_act)
    check_space_limit(single_act, "action")
    obs, info = envs.reset(seed=5)
    check_obs(obs, envs.observation_space, "reset")
    assert info == {}
    envs.action_space.seed(0)
    obs, reward, terminated, truncated, info = envs.step(envs.action_space.sample())
    check_obs(obs, envs.observation_space, "step")
  assert reward.shape == (NWORLD,) and reward.dtype == np.float32
  assert terminated.dtype == truncated.dtype == np.bool_
  assert info["final_obs"].shape == (NWORLD, 142) and info["_episode"].dtype == np.bool_
  # Reset with a seed is deterministic, and so is the step after it (Gymnasium's determinism checks).
  again, _ = envs.reset(seed=5)
  first, _ = envs.reset(seed=5)
  assert data_equivalence(again, first, exact=True)
  action = np.linspace(-1.0, 1.0, NWORLD * NU, dtype=np.float32).reshape(NWORLD, NU)
  step_a = envs.step(action)
  envs.reset(seed=5)
  assert data_equivalence(step_a, envs.step(action), exact=True)
  assert make_vec().single_observation_space.shape == (271,)
  with pytest.raises(MyoDexError, match="unknown obs 'paper'; accepted: default, myosuite"):
    make_vec(obs="paper")
  with pytest.raises(MyoDexError, match="unknown arrays 'jax'"):
    make_vec(arrays="jax")


def _myosuite_obs(ctx) -> np.ndarray:
  """MyoSuite's 142 observation values, concatenated here from the state: qpos, qvel, hand qpos error, a zero,
  object COM error and muscle activations."""
  qpos = ctx.qpos.numpy()
  return np.concatenate(
    (qpos, ctx.qvel.numpy(), qpos[:, :29] - ctx.target_robot.numpy(), np.zeros((len(qpos), 1)), ctx.obj_pos.numpy() - ctx.target_pos.numpy(), ctx.act.numpy()),
    axis=1,
  ).astype(np.float32)


def _angle(q_a: np.ndarray, q_b: np.ndarray) -> np.ndarray:
  return 2.0 * np.arccos(np.clip(np.abs(np.sum(q_a * q_b, -1)), 0.0, 1.0))


def test_steps_equal_myodex_env_and_episode_info_at_the_time_limit():
  length = 3
  envs = make_vec("myodex/MyoHandCupDrink-v0", obs="myosuite", max_episode_steps=length)
  reference = MyoDexEnv(vector_env_cfg("cup-drink1", NWORLD, obs="myosuite", max_episode_steps=length, physics=PHYSICS))
  obs, _ = envs.reset(seed=0)
  reset_obs = reference.reset()["policy"]
  torch.testing.assert_close(obs, reset_obs, rtol=0, atol=0)
  generator = torch.Generator().manual_seed(3)
  rewards, ctxs = [], []
  # Two episodes, so that the second one's return shows that the first one's was cleared.
  for step in range(2 * length):
    actions = torch.rand(NWORLD, NU, generator=generator) * 2.0 - 1.0
    obs, reward, terminated, truncated, info = envs.step(actions)
    expected = reference.step(actions)
    for got, want in ((obs, expected.obs["policy"]), (reward, expected.reward), (terminated, expected.terminated), (truncated, expected.time_out)):
      torch.testing.assert_close(got, want, rtol=0, atol=0)
    rewards.append(expected.reward.numpy())
    ctxs.append(expected.ctx)
    ended = (step + 1) % length == 0
    assert info["_final_obs"].tolist() == info["_episode"].tolist() == [ended] * NWORLD
    assert not terminated.any() and truncated.tolist() == [ended] * NWORLD
    if not ended:
      continue
    # The observation returned is the next episode's first; the finished one's last is in final_obs.
    torch.testing.assert_close(obs, reset_obs, rtol=0, atol=0)
    np.testing.assert_allclose(info["final_obs"].numpy(), _myosuite_obs(expected.ctx), rtol=0, atol=1e-6)
    episode = info["episode"]
    assert info["final_info"]["episode"] is episode
    pos_err = np.stack([c.pos_err.numpy() for c in ctxs])
    angle = np.stack([_angle(c.obj_quat.numpy(), c.target_quat.numpy()) for c in ctxs])
    np.testing.assert_allclose(episode["r"].numpy(), np.sum(rewards, 0), rtol=1e-6)
    np.testing.assert_array_equal(episode["l"].numpy(), length)
    np.testing.assert_allclose(episode["success"].numpy(), np.mean(pos_err < 0.01, 0), atol=1e-7)
    np.testing.assert_allclose(episode["error"].numpy(), pos_err.mean(0), rtol=1e-5)
    np.testing.assert_allclose(episode["orientation"].numpy(), angle.mean(0), rtol=1e-4, atol=1e-5)
    assert 0.0 < pos_err.mean() < 0.25
    rewards, ctxs = [], []


def test_a_lost_object_terminates_and_is_not_truncated():
  cfg = vector_env_cfg("airplane-fly1", 2, physics=PHYSICS)
  cfg.terminations = TerminationCfg(object_fail=0.0)
  envs = MyoDexVectorEnv(cfg)
  envs.reset()
  _, _, terminated, truncated, info = envs.step(np.zeros((2, NU), dtype=np.float32))
  assert terminated.tolist() == [True, True] and truncated.tolist() == [False, False]
  assert info["_episode"].tolist() == [True, True] and info["episode"]["l"].tolist() == [1, 1]
