"""The rotation helpers against MuJoCo's own, and the reset rows of the observed context against a recomputation.

`MyoDexEnv.step` does not recompute the context of the worlds it resets: it takes their rows from the context of
the last `reset()`. These tests check that this gives the observations a context computed from the physics state
after the reset would give, to the last bit, on both backends.
"""

import math

import mujoco
import numpy as np
import pytest
import torch

from myodex_warp.envs.config import EnvCfg
from myodex_warp.envs.myodex_env import NU, MyoDexEnv
from myodex_warp.mdp import math as mdp_math
from myodex_warp.mdp import observations as obs_lib
from myodex_warp.mdp.context import StepContext, where_context
from myodex_warp.sim.physics import PhysicsCfg


def _random_quats(rng: np.random.Generator, n: int) -> np.ndarray:
  q = rng.normal(size=(n, 4))
  return q / np.linalg.norm(q, axis=-1, keepdims=True)


def test_mat_to_quat_matches_mju_mat2quat():
  """Random rotations and rotations near a half-turn about random axes: every branch of the closed form is taken."""
  rng = np.random.default_rng(11)
  axes = _random_quats(rng, 300)[:, 1:]
  axes /= np.linalg.norm(axes, axis=-1, keepdims=True)
  angle = math.pi - 1e-3
  near_half = np.concatenate((np.full((300, 1), math.cos(angle / 2)), math.sin(angle / 2) * axes), -1)
  quats = np.concatenate((_random_quats(rng, 1000), near_half, [[1.0, 0.0, 0.0, 0.0]]))
  mats = np.zeros((len(quats), 9))
  expected = np.zeros((len(quats), 4))
  for i, q in enumerate(quats):
    mujoco.mju_quat2Mat(mats[i], q)
    mujoco.mju_mat2Quat(expected[i], mats[i])
  expected[expected[:, 0] < 0] *= -1.0
  mats = mats.reshape(-1, 3, 3)
  assert all(np.any(np.argmax(np.abs(expected), -1) == k) for k in range(4))
  np.testing.assert_allclose(mdp_math.mat_to_quat(torch.tensor(mats)).numpy(), expected, atol=1e-12)
  np.testing.assert_allclose(mdp_math.mat_to_quat(torch.tensor(mats, dtype=torch.float32)).numpy(), expected, atol=1e-6)
  # Leading batch dimensions are kept.
  assert mdp_math.mat_to_quat(torch.tensor(mats[:6]).reshape(2, 3, 3, 3)).shape == (2, 3, 4)


def test_quat_mul_matches_mju_mulquat():
  rng = np.random.default_rng(12)
  a, b = rng.normal(size=(500, 4)), rng.normal(size=(500, 4))
  product, product_conj, b_conj = np.zeros((500, 4)), np.zeros((500, 4)), np.zeros(4)
  for i in range(500):
    mujoco.mju_mulQuat(product[i], a[i], b[i])
    mujoco.mju_negQuat(b_conj, b[i])
    mujoco.mju_mulQuat(product_conj[i], a[i], b_conj)
  ta, tb = torch.tensor(a), torch.tensor(b)
  np.testing.assert_allclose(mdp_math.quat_mul(ta, tb).numpy(), product, atol=1e-12)
  np.testing.assert_allclose(mdp_math.quat_mul_conj(ta, tb).numpy(), product_conj, atol=1e-12)
  np.testing.assert_allclose(mdp_math.quat_mul(ta, mdp_math.quat_conj(tb)).numpy(), product_conj, atol=1e-12)
  np.testing.assert_allclose(mdp_math.quat_mul(ta.float(), tb.float()).numpy(), product, rtol=1e-5, atol=1e-5)


def test_hinge_angular_velocity_matches_mujoco():
  """Against the angular velocity MuJoCo computes for a body on three nested hinges about x, y and z."""
  model = mujoco.MjModel.from_xml_string(
    """<mujoco><worldbody><body name="b"><geom size="0.1"/>
    <joint type="hinge" axis="1 0 0"/><joint type="hinge" axis="0 1 0"/><joint type="hinge" axis="0 0 1"/>
    </body></worldbody></mujoco>"""
  )
  data = mujoco.MjData(model)
  rng = np.random.default_rng(13)
  qpos, qvel = rng.uniform(-math.pi, math.pi, size=(50, 3)), rng.normal(size=(50, 3))
  expected, velocity = np.zeros((50, 3)), np.zeros(6)
  for i in range(50):
    data.qpos[:], data.qvel[:] = qpos[i], qvel[i]
    mujoco.mj_forward(model, data)
    mujoco.mj_objectVelocity(model, data, mujoco.mjtObj.mjOBJ_BODY, 1, velocity, 0)
    expected[i] = velocity[:3]
  actual = mdp_math.hinge_angular_velocity(torch.tensor(qpos), torch.tensor(qvel)).numpy()
  np.testing.assert_allclose(actual, expected, atol=1e-12)


def _make_env(backend: str, num_envs: int) -> MyoDexEnv:
  """Three objects, episodes of 3 steps, and the critic terms, so that every field of the context is observed."""
  cfg = EnvCfg(
    tasks=("cup-drink1", "airplane-fly1", "hammer-use1"),
    num_envs=num_envs,
    episode_length=3,
    physics=PhysicsCfg(backend=backend, nthread=2),
    observations=obs_lib.ObservationCfg(critic_extra=("hand_obj_offset", "lift_state")),
  )
  return MyoDexEnv(cfg)


@pytest.mark.parametrize(("backend", "num_envs", "nstep"), [("mujoco", 6, 12), ("warp", 3, 5)])
def test_reset_rows_match_a_recomputed_context(backend, num_envs, nstep):
  env = _make_env(backend, num_envs)
  # Staggered clocks, so that most steps reset some worlds and step on the others; set in place, as a caller may.
  env.step_count.copy_(torch.arange(env.num_envs) % 3)
  gen = torch.Generator().manual_seed(4)
  mixed = 0
  for k in range(nstep):
    result = env.step(torch.rand(env.num_envs, NU, generator=gen) * 2.0 - 1.0)
    done = result.terminated | result.time_out
    mixed += int(bool(done.any() and not done.all()))
    expected = env.observe(env._context())
    for group in ("policy", "critic"):
      assert torch.equal(result.obs[group], expected[group]), (k, group)
  assert mixed >= nstep - 1


def test_where_context_selects_rows():
  env = _make_env("mujoco", 4)
  gen = torch.Generator().manual_seed(5)
  env.step(torch.rand(env.num_envs, NU, generator=gen) * 2.0 - 1.0)
  moved = env._context()
  mask = torch.tensor([True, False, False, True])
  merged = where_context(mask, env._reset_ctx, moved)
  for name in StepContext.__dataclass_fields__:
    value, a, b = getattr(merged, name), getattr(env._reset_ctx, name), getattr(moved, name)
    if name == "table":
      assert value is moved.table
      continue
    assert torch.equal(value[mask], a[mask]) and torch.equal(value[~mask], b[~mask]), name
