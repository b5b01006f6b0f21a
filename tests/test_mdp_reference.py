"""The project's task terms against an independent NumPy implementation of MyoSuite 2.12.2's TrackEnv (SPEC §3).

The reference below is written from `myosuite/envs/myo/myodm/myodm_v0.py` (observation, reward, termination) with
MyoSuite's own `mat2quat` (eigenvector method) and `quatDiff2Vel` copied from `myosuite/utils/quat_math.py`, in
float64 and one state at a time. The project computes the same terms batched in float32 torch, so they must agree
to float32 precision on the same MjData states: states of random-control rollouts from the pre-grasp, reference
playbacks (the object lifted), and displaced states that terminate by either test. The states of four tasks go
through one `step_context` call, so the per-world task and frame gathers (and the held last frame of a short
reference) are checked too. The episode metrics are checked against hand-computed values.
"""

import math
from types import SimpleNamespace

import mujoco
import numpy as np
import pytest
import torch

from myodex_warp.envs.config import EnvCfg
from myodex_warp.envs.myodex_env import MyoDexEnv
from myodex_warp.errors import MyoDexError
from myodex_warp.mdp import math as mdp_math
from myodex_warp.mdp import observations, rewards, terminations
from myodex_warp.mdp.context import TaskTable, step_context
from myodex_warp.mdp.metrics import EpisodeMetrics
from myodex_warp.sim.scene import load_task
from myodex_warp.tasks import registry

TASKS = ("cup-drink1", "airplane-fly1", "hammer-use1", "phone-lift")
"""Three 100-frame tasks and the shortest reference (47 frames), padded in the task table."""
ROLLOUT_STEPS = 30
RTOL, ATOL = 1e-5, 1e-6
"""float32 against float64: relative 1e-5, and 1e-6 absolute for entries near zero."""


# MyoSuite's quat_math, copied (single quaternions and matrices).


def mat2quat(mat):
  """Convert Rotation Matrix to Quaternion"""
  mat = np.asarray(mat, dtype=np.float64)
  Qxx, Qyx, Qzx = mat[..., 0, 0], mat[..., 0, 1], mat[..., 0, 2]
  Qxy, Qyy, Qzy = mat[..., 1, 0], mat[..., 1, 1], mat[..., 1, 2]
  Qxz, Qyz, Qzz = mat[..., 2, 0], mat[..., 2, 1], mat[..., 2, 2]
  # Fill only lower half of symmetric matrix
  K = np.zeros(mat.shape[:-2] + (4, 4), dtype=np.float64)
  K[..., 0, 0] = Qxx - Qyy - Qzz
  K[..., 1, 0] = Qyx + Qxy
  K[..., 1, 1] = Qyy - Qxx - Qzz
  K[..., 2, 0] = Qzx + Qxz
  K[..., 2, 1] = Qzy + Qyz
  K[..., 2, 2] = Qzz - Qxx - Qyy
  K[..., 3, 0] = Qyz - Qzy
  K[..., 3, 1] = Qzx - Qxz
  K[..., 3, 2] = Qxy - Qyx
  K[..., 3, 3] = Qxx + Qyy + Qzz
  K /= 3.0
  q = np.empty(K.shape[:-2] + (4,))
  it = np.nditer(q[..., 0], flags=["multi_index"])
  while not it.finished:
    # Use Hermitian eigenvectors, values for speed
    vals, vecs = np.linalg.eigh(K[it.multi_index])
    # Select largest eigenvector, reorder to w,x,y,z quaternion
    q[it.multi_index] = vecs[[3, 0, 1, 2], np.argmax(vals)]
    # Prefer quaternion with positive w
    # (q * -1 corresponds to same rotation as q)
    if q[it.multi_index][0] < 0:
      q[it.multi_index] *= -1
    it.iternext()
  return q


def mulQuat(qa, qb):
  res = np.zeros(4)
  res[0] = qa[0] * qb[0] - qa[1] * qb[1] - qa[2] * qb[2] - qa[3] * qb[3]
  res[1] = qa[0] * qb[1] + qa[1] * qb[0] + qa[2] * qb[3] - qa[3] * qb[2]
  res[2] = qa[0] * qb[2] - qa[1] * qb[3] + qa[2] * qb[0] + qa[3] * qb[1]
  res[3] = qa[0] * qb[3] + qa[1] * qb[2] - qa[2] * qb[1] + qa[3] * qb[0]
  return res


def negQuat(quat):
  return np.array([quat[0], -quat[1], -quat[2], -quat[3]])


def quat2Vel(quat, dt=1):
  axis = quat[1:].copy()
  sin_a_2 = np.sqrt(np.sum(axis**2))
  axis = axis / (sin_a_2 + 1e-8)
  speed = 2 * np.arctan2(sin_a_2, quat[0]) / dt
  return speed, axis


def quatDiff2Vel(quat1, quat2, dt):
  diff = mulQuat(quat2, negQuat(quat1))
  return quat2Vel(diff, dt)


# TrackEnv's terms for one MjData state (float64).


def reference_terms(scene, state: dict, step: int, z0: float) -> dict:
  """MyoSuite's observation (142), reward and termination of an MjData `state` at control step `step`."""
  ref = scene.reference
  frame = min(step, ref.nframe - 1)
  target_pos, target_rot = ref.object[frame, :3], ref.object[frame, 3:]
  obj_com = state["xipos"][scene.object_body].copy()
  obj_rot = mat2quat(np.reshape(state["ximat"][scene.object_body].copy(), (3, 3)))
  base_error = obj_com - state["xipos"][scene.wrist_body]
  obj_com_err = obj_com - target_pos
  qpos = state["qpos"]
  obs = np.concatenate((qpos, state["qvel"], qpos[:29] - ref.robot[frame], [0.0], obj_com_err, state["act"]))
  pos_err = np.sqrt(np.sum(np.square(target_pos - obj_com)))
  rot_err = np.abs(quatDiff2Vel(target_rot, obj_rot, 1)[0])
  lift_z = z0 + 0.02
  lifted = bool(target_pos[2] >= lift_z and obj_com[2] >= lift_z)
  object_term = np.sum(np.square(obj_com_err)) >= 0.25**2
  hand_term = np.sum(np.square(base_error)) >= 0.25**2
  terminated = bool(object_term or hand_term)
  reward = (
    np.exp(-50.0 * (pos_err + 0.1 * rot_err / np.pi))
    + np.exp(-40.0 * np.sqrt(np.sum(np.square(base_error))))
    + float(lifted)
    - 2.0 * float(terminated)
  )
  return {
    "obs": obs,
    "reward": reward,
    "terminated": terminated,
    "object_term": bool(object_term),
    "hand_term": bool(hand_term),
    "lifted": lifted,
    "pos_err": pos_err,
    "rot_err": rot_err,
  }


def _resting_com_height(scene) -> float:
  """z0: the object COM height at qpos0, computed here from a fresh MjData."""
  data = mujoco.MjData(scene.model)
  mujoco.mj_forward(scene.model, data)
  return float(data.xipos[scene.object_body, 2])


def _snapshot(data: mujoco.MjData) -> dict:
  return {k: getattr(data, k).copy() for k in ("qpos", "qvel", "act", "xipos", "ximat")}


def _task_states(scene, rng: np.random.Generator) -> list[tuple[dict, int]]:
  """(state, control step) pairs of one task: a random rollout, reference playbacks and displaced states."""
  model = scene.model
  muscle = model.actuator_dyntype == mujoco.mjtDyn.mjDYN_MUSCLE
  data = mujoco.MjData(model)
  data.qpos[:] = scene.qpos_init
  mujoco.mj_forward(model, data)
  states = [(_snapshot(data), 0)]
  for k in range(1, ROLLOUT_STEPS + 1):
    a = rng.uniform(-1.0, 1.0, model.nu)
    data.ctrl[:] = np.where(muscle, 1.0 / (1.0 + np.exp(-5.0 * (a - 0.5))), a)
    mujoco.mj_step(model, data, nstep=10)
    mujoco.mj_forward(model, data)
    states.append((_snapshot(data), k))

  ref = scene.reference

  def playback(frame: int, arm_shift: float = 0.0) -> dict:
    """The hand at the reference posture of `frame`, the object's slides at its target position."""
    d = mujoco.MjData(model)
    d.qpos[:] = scene.qpos_init
    d.qpos[:29] = ref.robot[frame]
    d.qpos[29:32] = ref.object[frame, :3]
    d.qpos[0] += arm_shift
    mujoco.mj_forward(model, d)
    return _snapshot(d)

  last = ref.nframe - 1
  highest = int(np.argmax(ref.object[:, 2]))
  for frame in (ref.nframe // 3, highest, last):
    states.append((playback(frame), frame))
  # After the end of the reference the last frame is held.
  states.append((playback(last), last + 25))
  # The target's highest frame read at step 0: the object far from the target, the hand still at it.
  states.append((playback(highest), 0))
  # The arm moved 0.5 m along x: the object at its target, the lunate far from it.
  states.append((playback(highest, arm_shift=0.5), highest))
  return states


@pytest.fixture(scope="module")
def scenes():
  return [load_task(n) for n in TASKS]


@pytest.fixture(scope="module")
def batch(scenes):
  """Every state of every task, stacked, with its task index, control step and NumPy reference terms."""
  rng = np.random.default_rng(7)
  rows, task, step, expected = [], [], [], []
  for t, scene in enumerate(scenes):
    z0 = _resting_com_height(scene)
    for state, k in _task_states(scene, rng):
      rows.append(state)
      task.append(t)
      step.append(k)
      expected.append(reference_terms(scene, state, k, z0))
  stacked = {k: torch.tensor(np.stack([r[k] for r in rows])) for k in rows[0]}
  stacked["ximat"] = stacked["ximat"].reshape(len(rows), -1, 3, 3)
  vocabulary = tuple(t.name for t in registry.split("all90"))
  # MyoSuite's own comparison: the reference's joint-space pose is the target.
  table = TaskTable.build(scenes, vocabulary, "cpu", "myosuite")
  ctx = step_context(
    table,
    torch.tensor(task),
    torch.tensor(step),
    stacked["qpos"],
    stacked["qvel"],
    stacked["act"],
    stacked["xipos"],
    stacked["ximat"],
    scenes[0].object_body,
    scenes[0].wrist_body,
  )
  return SimpleNamespace(ctx=ctx, expected=expected, task=np.array(task))


def _expected(batch, key: str) -> np.ndarray:
  out = np.full(len(batch.expected), np.nan)
  for i, e in enumerate(batch.expected):
    out[i] = e[key]
  return out


def test_states_cover_every_case(batch, scenes):
  """The states include lifted objects and both kinds of termination, in more than one task."""
  assert all(s.object_body == scenes[0].object_body and s.wrist_body == scenes[0].wrist_body for s in scenes)
  lifted = _expected(batch, "lifted").astype(bool)
  object_term = _expected(batch, "object_term").astype(bool)
  hand_term = _expected(batch, "hand_term").astype(bool)
  assert len(np.unique(batch.task[lifted])) >= 2
  assert (object_term & ~hand_term).any() and (hand_term & ~object_term).any()
  assert (~object_term & ~hand_term & ~lifted).sum() >= ROLLOUT_STEPS
  # The rollouts move the object off its pre-grasp and the rotation error spans more than a few degrees.
  assert np.ptp(_expected(batch, "rot_err")) > 0.5


def test_observation_matches_myosuite(batch):
  o = observations.ObsInput(ctx=batch.ctx, obj_pos=batch.ctx.obj_pos)
  actual = observations.compute(observations.MYOSUITE_TERMS, o).numpy()
  expected = np.full((len(batch.expected), 142), np.nan)
  for i, e in enumerate(batch.expected):
    expected[i] = e["obs"]
  assert actual.shape == (len(batch.expected), 142)
  np.testing.assert_allclose(actual, expected, rtol=RTOL, atol=ATOL)


def test_errors_match_myosuite(batch):
  np.testing.assert_allclose(batch.ctx.pos_err.numpy(), _expected(batch, "pos_err"), rtol=RTOL, atol=ATOL)
  np.testing.assert_allclose(batch.ctx.rot_err.numpy(), _expected(batch, "rot_err"), rtol=RTOL, atol=1e-5)


def test_termination_matches_myosuite(batch):
  terminated = terminations.object_lost(terminations.TerminationCfg(), batch.ctx).numpy()
  np.testing.assert_array_equal(terminated, _expected(batch, "terminated").astype(bool))


def test_reward_matches_myosuite(batch):
  terminated = terminations.object_lost(terminations.TerminationCfg(), batch.ctx)
  total, terms = rewards.compute_rewards(rewards.RewardCfg(), batch.ctx, terminated)
  np.testing.assert_allclose(total.numpy(), _expected(batch, "reward"), rtol=RTOL, atol=ATOL)
  np.testing.assert_array_equal(terms["lift_bonus"].numpy(), _expected(batch, "lifted"))
  np.testing.assert_array_equal(terms["termination"].numpy(), -2.0 * _expected(batch, "terminated"))


def _random_quats(rng: np.random.Generator, n: int) -> np.ndarray:
  q = rng.normal(size=(n, 4))
  return q / np.linalg.norm(q, axis=-1, keepdims=True)


def _quat_to_mat(q: np.ndarray) -> np.ndarray:
  mats = np.full((len(q), 9), np.nan)
  for i, qi in enumerate(q):
    mujoco.mju_quat2Mat(mats[i], qi)
  return mats.reshape(-1, 3, 3)


def test_mat_to_quat_is_myosuite_mat2quat():
  rng = np.random.default_rng(1)
  quats = _random_quats(rng, 200)
  # Near half-turns, where w is small and a different branch of the closed form is taken.
  axis = _random_quats(rng, 20)[:, 1:]
  axis /= np.linalg.norm(axis, axis=-1, keepdims=True)
  half = np.concatenate((np.full((20, 1), math.cos((math.pi - 1e-3) / 2)), math.sin((math.pi - 1e-3) / 2) * axis), -1)
  mats = _quat_to_mat(np.concatenate((quats, half, [[1.0, 0.0, 0.0, 0.0]])))
  expected = np.stack([mat2quat(m) for m in mats])
  actual = mdp_math.mat_to_quat(torch.tensor(mats)).numpy()
  np.testing.assert_allclose(actual, expected, atol=1e-10)
  actual32 = mdp_math.mat_to_quat(torch.tensor(mats, dtype=torch.float32)).numpy()
  np.testing.assert_allclose(actual32, expected, atol=2e-6)
  # Exact half-turns (w = 0): the sign is arbitrary in both, the rotation is the same.
  exact = np.concatenate((np.zeros((20, 1)), axis), -1)
  mats = _quat_to_mat(exact)
  actual = mdp_math.mat_to_quat(torch.tensor(mats)).numpy()
  dots = np.abs(np.sum(actual * np.stack([mat2quat(m) for m in mats]), -1))
  np.testing.assert_allclose(dots, 1.0, atol=1e-10)


def test_rotation_angle_is_myosuite_quat_diff2vel():
  """Including targets stored with w < 0, for which MyoSuite's angle goes the long way round (> π)."""
  rng = np.random.default_rng(2)
  q_obj = _random_quats(rng, 300)
  q_obj[q_obj[:, 0] < 0] *= -1.0
  q_tgt = _random_quats(rng, 300)
  q_tgt[:100, 0] = -np.abs(q_tgt[:100, 0])
  expected = np.full(300, np.nan)
  for i in range(300):
    expected[i] = np.abs(quatDiff2Vel(q_tgt[i], q_obj[i], 1)[0])
  actual = mdp_math.rotation_angle(torch.tensor(q_obj), torch.tensor(q_tgt)).numpy()
  np.testing.assert_allclose(actual, expected, atol=1e-12)
  assert (expected > math.pi).sum() >= 20
  actual32 = mdp_math.rotation_angle(torch.tensor(q_obj, dtype=torch.float32), torch.tensor(q_tgt, dtype=torch.float32)).numpy()
  np.testing.assert_allclose(actual32, expected, atol=1e-5)


def _metric_step(errors, angles, flips=(False, False, False), heights=(0.0, 0.0, 0.0)) -> SimpleNamespace:
  """A context of three worlds: position errors, object rotations of `angles` about z from an identity target, and
  the object COM's `heights` against a `lifted` height of 0.05 m."""
  angles = torch.tensor(angles, dtype=torch.float64)
  quat = torch.stack((torch.cos(angles / 2), torch.zeros(3, dtype=torch.float64), torch.zeros(3, dtype=torch.float64), torch.sin(angles / 2)), -1)
  quat = torch.where(torch.tensor(flips)[:, None], -quat, quat)
  return SimpleNamespace(
    pos_err=torch.tensor(errors, dtype=torch.float32),
    obj_quat=quat.float(),
    target_quat=torch.tensor([[1.0, 0.0, 0.0, 0.0]] * 3),
    obj_pos=torch.tensor([[0.1, 0.2, z] for z in heights]),
    lifted_z=torch.full((3,), 0.05),
  )


def test_episode_metrics_hand_computed():
  """L = 4; worlds of tasks (0, 1, 1). World 0 and 2 time out at step 4, world 1 terminates at step 2 and then
  runs a second episode (steps 3-6) that ends non-finite; the metrics of each pop are computed by hand. World 0
  lifts its object at step 3 only, world 1 in its second episode only, world 2 comes within 1 mm of the height."""
  metrics = EpisodeMetrics(nworld=3, ntask=2, episode_length=4, device="cpu")
  task = torch.tensor([0, 1, 1])
  valid = torch.ones(3, dtype=torch.bool)
  none = torch.zeros(3, dtype=torch.bool)
  w0 = [0.005, 0.002, 0.009, 0.001]
  w1 = [0.003, 0.3, 0.001, 0.001]
  w2 = [0.02, 0.008, 0.004, 0.0095]
  a0 = [0.1, 0.2, 0.3, 0.4]
  a1 = [0.5, 1.0, 2.0, 2.0]
  z0 = [0.03, 0.04, 0.051, 0.02]
  for t in range(4):
    step = _metric_step([w0[t], w1[t], w2[t]], [a0[t], a1[t], 0.2], flips=(t == 1, t == 1, False), heights=(z0[t], 0.01, 0.049))
    metrics.accumulate(step, valid)
    if t == 1:
      metrics.finish(torch.tensor([False, True, False]), task, none)
  metrics.finish(torch.tensor([True, False, True]), task, none)
  out = metrics.pop(("a", "b"))
  assert out["a"] == pytest.approx(
    {"episodes": 1, "success": 1.0, "error": np.mean(w0), "orientation": np.mean(a0), "solved": 1.0, "length": 4, "lifted": 1.0, "nonfinite": 0},
    rel=1e-6,
  )
  # Task b: world 1's first episode (2 steps, 1 success of 4) and world 2's (3 successes of 4, not solved).
  assert out["b"] == pytest.approx(
    {
      "episodes": 2,
      "success": (1 / 4 + 3 / 4) / 2,
      "error": (np.mean(w1[:2]) + np.mean(w2)) / 2,
      "orientation": (np.mean(a1[:2]) + 0.2) / 2,
      "solved": 0.0,
      "length": 3,
      "lifted": 0.0,
      "nonfinite": 0,
    },
    rel=1e-6,
  )
  # World 1's second episode: 2 hits at steps 3-4, a miss at step 5, a non-finite step 6 that ends it.
  metrics.accumulate(_metric_step([0.5, 0.02, 0.5], [0.0, 0.0, 0.0], heights=(0.0, 0.08, 0.0)), valid)
  nan_step = _metric_step([0.5, float("nan"), 0.5], [0.0, 0.0, 0.0])
  nan_step.obj_quat[1] = float("nan")
  nan_step.obj_pos[1] = float("nan")
  metrics.accumulate(nan_step, torch.tensor([True, False, True]))
  metrics.finish(torch.tensor([False, True, False]), task, torch.tensor([False, True, False]))
  out = metrics.pop(("a", "b"))
  assert set(out) == {"b"}
  assert out["b"]["episodes"] == 1 and out["b"]["nonfinite"] == 1
  assert out["b"]["success"] == pytest.approx(2 / 4)
  assert out["b"]["length"] == 4
  assert out["b"]["lifted"] == 1.0
  assert math.isfinite(out["b"]["error"]) and math.isfinite(out["b"]["orientation"])
  assert metrics.pop(("a", "b")) == {}


@pytest.mark.parametrize(("task", "com_above_mm"), [("airplane-fly1", 27.8), ("wineglass-drink2", 42.1), ("stamp-stamp1", 29.4)])
def test_resting_object_is_above_its_target_as_in_myosuite(task, com_above_mm):
  # MyoSuite mounts the object body 35 mm above the slide joints that the reset sets to object_init, and
  # its task terms compare the COM with the reference: at rest the target is out of reach (docs/training.md).
  scene = load_task(task)
  data = mujoco.MjData(scene.model)
  data.qpos[:] = scene.qpos_init
  mujoco.mj_forward(scene.model, data)
  init = np.asarray(scene.reference.object_init)[:3]
  np.testing.assert_allclose(data.xpos[scene.object_body] - init, [0.0, 0.0, 0.035], atol=1e-9)
  assert 1000 * (data.xipos[scene.object_body][2] - init[2]) == pytest.approx(com_above_mm, abs=0.05)


def test_lifted_counts_from_the_pregrasp_while_the_bonus_counts_from_qpos0():
  """MyoSuite's lift-bonus height is 2 cm above the object's COM at qpos0; waterbottle-shake1's pre-grasp holds the
  bottle's COM above that, so a hand that does nothing earns the bonus at every step. The `lifted` metric counts
  2 cm above the pre-grasp's COM, computed here by MuJoCo C's forward kinematics: the same episode is not lifted."""
  scene = load_task("waterbottle-shake1")
  data = mujoco.MjData(scene.model)
  mujoco.mj_forward(scene.model, data)
  qpos0_com = data.xipos[scene.object_body][2]
  data.qpos[:] = scene.qpos_init
  mujoco.mj_forward(scene.model, data)
  pregrasp_com = data.xipos[scene.object_body][2]
  assert 1000 * (pregrasp_com - qpos0_com) == pytest.approx(33.0, abs=0.5)
  assert scene.lifted_z == pytest.approx(pregrasp_com + 0.02, abs=1e-9)
  env = MyoDexEnv(EnvCfg(tasks=("waterbottle-shake1",), num_envs=2))
  env.reset()
  bonus = []
  for _ in range(env.max_episode_length):
    result = env.step(torch.zeros(2, env.num_actions))
    bonus.append(result.terms["lift_bonus"].numpy())
    if result.terminated.all():
      break
  # The default mount does not hold the hand up: it falls 25 cm from the bottle, MyoSuite's hand termination, at
  # step 11, before the target moves.
  assert result.terminated.all() and len(bonus) < 20
  np.testing.assert_array_equal(np.stack(bonus), 1.0)
  assert env.pop_metrics()["waterbottle-shake1"]["lifted"] == 0.0


def test_fingertips_to_object_in_the_pregrasp_of_hammer_use1():
  """exp(-20 × mean distance of the five distal phalanges' COMs to the object's COM), from MuJoCo C's xipos of the
  pre-grasp, against the env's term on the same state."""
  scene = load_task("hammer-use1")
  data = mujoco.MjData(scene.model)
  data.qpos[:] = scene.qpos_init
  mujoco.mj_forward(scene.model, data)
  tips = [scene.model.body(b).id for b in ("distal_thumb", "distph2", "distph3", "distph4", "distph5")]
  distance = np.linalg.norm(data.xipos[tips] - data.xipos[scene.object_body], axis=1).mean()
  env = MyoDexEnv(EnvCfg(tasks=("hammer-use1",), num_envs=2, rewards=rewards.RewardCfg(weights={"fingertips_to_object": 1.0})))
  env.reset()
  ctx = env._context()
  np.testing.assert_allclose(rewards.fingertips_to_object(ctx).numpy(), np.exp(-20.0 * distance), rtol=1e-5)
  # The fingers of the pre-grasp lie 3-10 cm from the hammer's COM: the term is neither 0 nor 1 there.
  assert 0.03 < distance < 0.1
  without_points = SimpleNamespace(hand_points=torch.zeros(2, 0, 3), obj_pos=torch.zeros(2, 3))
  with pytest.raises(MyoDexError, match="point bodies"):
    rewards.fingertips_to_object(without_points)


def test_object_position_tracking_ignores_the_rotation_that_object_tracking_counts():
  """exp(-50 ‖Δp‖) at 0, 1 and 2 cm (1, e^-0.5, e^-1), the same with the object turned 1.7 rad, where MyoSuite's
  exp(-50 (‖Δp‖ + 0.1 θ/π)) falls to e^-(50 · 0.0541) = 0.067 times its value at 0 rad."""
  pos_err = torch.tensor([0.0, 0.01, 0.02])
  for rot_err in (0.0, 1.7):
    ctx = SimpleNamespace(pos_err=pos_err, rot_err=torch.full((3,), rot_err))
    np.testing.assert_allclose(rewards.object_position_tracking(ctx).numpy(), [1.0, 0.60653066, 0.36787944], rtol=1e-6)
  np.testing.assert_allclose(rewards.object_tracking(ctx).numpy() / rewards.object_position_tracking(ctx).numpy(), 0.06688, rtol=1e-3)
  assert rewards.RewardCfg().weights["object_position_tracking"] == 0.0


def test_object_precision_is_a_narrow_kernel_of_the_position_error():
  """exp(-200 ‖Δp‖) at 0, 0.5 and 1.5 cm (1, e^-1, e^-3), weight 0 unless set."""
  ctx = SimpleNamespace(pos_err=torch.tensor([0.0, 0.005, 0.015]))
  np.testing.assert_allclose(rewards.object_precision(ctx).numpy(), [1.0, 0.36787944, 0.04978707], rtol=1e-6)
  assert rewards.RewardCfg().weights["object_precision"] == 0.0


def test_object_approach_is_a_wide_kernel_of_the_position_error():
  """exp(-5 ‖Δp‖) at 0, 10 and 30 cm (1, e^-0.5, e^-1.5), and a weight that adds it to MyoSuite's sum."""
  ctx = SimpleNamespace(pos_err=torch.tensor([0.0, 0.1, 0.3]))
  np.testing.assert_allclose(rewards.object_approach(ctx).numpy(), [1.0, 0.60653066, 0.22313016], rtol=1e-6)
  cfg = rewards.RewardCfg()
  assert cfg.weights["object_approach"] == 0.0
  cfg.weights["object_approach"] = 2.0
  cfg.weights = {k: w for k, w in cfg.weights.items() if k == "object_approach"}
  total, terms = rewards.compute_rewards(cfg, ctx, torch.zeros(3, dtype=torch.bool))
  np.testing.assert_allclose(total.numpy(), [2.0, 1.21306132, 0.44626032], rtol=1e-6)
