"""The batched environment: resets, the reference clock, non-finite worlds, mixed batches, rsl-rl, world shares
and observation layout.

Physics runs on the MuJoCo C backend (fast on the CPU). What is checked is the env's bookkeeping on top of the
task terms (which tests/test_mdp_reference.py checks against MyoSuite): every world resets exactly to its own
task's pre-grasp and only when finished, the target is read at frame min(k, N - 1) including after the end of a
reference, a world whose state turns non-finite is reset, penalised and counted, a 14-task batch trains under
rsl-rl, and the observation noise touches only the observed object position.
"""

import math

import mujoco
import numpy as np
import pytest
import torch
from rsl_rl.runners import OnPolicyRunner

from myodex_warp.envs.config import EnvCfg
from myodex_warp.envs.myodex_env import NU, MyoDexEnv, assign_worlds
from myodex_warp.envs.rsl_rl import RslRlVecEnv
from myodex_warp.errors import MyoDexError
from myodex_warp.mdp import observations as obs_lib
from myodex_warp.mdp.terminations import TerminationCfg
from myodex_warp.sim.physics import PhysicsCfg
from myodex_warp.sim.scene import load_task, reference_path
from myodex_warp.tasks import registry
from myodex_warp.tasks.reference import load_reference

TASKS = ("cup-drink1", "airplane-fly1", "hammer-use1")
"""Three objects in four worlds (the first task twice)."""
DIMS = {
  "qpos": 35,
  "qvel": 35,
  "hand_qpos_err": 29,
  "placeholder": 1,
  "obj_com_err": 3,
  "act": 39,
  "obj_rot_err": 4,
  "obj_velocity": 6,
  "target_lookahead": 21,
  "time_encoding": 8,
  "task_onehot": 90,
}


def make_env(tasks=TASKS, num_envs=4, backend="mujoco", **overrides) -> MyoDexEnv:
  return MyoDexEnv(EnvCfg(tasks=tasks, num_envs=num_envs, physics=PhysicsCfg(backend=backend, nthread=2), **overrides))


def random_actions(env: MyoDexEnv, generator: torch.Generator) -> torch.Tensor:
  return torch.rand(env.num_envs, NU, generator=generator) * 2.0 - 1.0


def pregrasp(env: MyoDexEnv) -> np.ndarray:
  """(nworld, nq) each world's task's pre-grasp qpos, from freshly loaded scenes."""
  return np.stack([load_task(env.task_names[t]).qpos_init for t in env.world_task_np])


def offsets(terms: tuple[str, ...]) -> dict[str, slice]:
  """Column slice of each term in an observation of `terms`."""
  out, start = {}, 0
  for t in terms:
    out[t] = slice(start, start + DIMS[t])
    start += DIMS[t]
  return out


def test_reset_puts_every_world_at_its_pregrasp():
  env = make_env()
  gen = torch.Generator().manual_seed(0)
  for _ in range(3):
    env.step(random_actions(env, gen))
  for state in (env.physics.qpos, env.physics.qvel, env.physics.act, env.physics.xipos):
    state.fill_(float("nan"))
  obs = env.reset()
  expected = pregrasp(env)
  np.testing.assert_array_equal(env.physics.qpos.numpy(), expected)
  np.testing.assert_array_equal(env.physics.qvel.numpy(), 0.0)
  np.testing.assert_array_equal(env.physics.act.numpy(), 0.0)
  np.testing.assert_array_equal(env.step_count.numpy(), 0)
  # The kinematics the first observation reads are those of the pre-grasp in each world's own model.
  for w, t in enumerate(env.world_task_np):
    scene = load_task(env.task_names[t])
    data = mujoco.MjData(scene.model)
    data.qpos[:] = scene.qpos_init
    mujoco.mj_forward(scene.model, data)
    np.testing.assert_allclose(env.physics.xipos[w].numpy(), data.xipos, atol=1e-12)
  assert torch.isfinite(obs["policy"]).all()


@pytest.mark.parametrize("action, muscle_ctrl", [(0.0, 1.0 / (1.0 + math.exp(2.5))), (1.0, 1.0 / (1.0 + math.exp(-2.5))), (-1.0, 1.0 / (1.0 + math.exp(7.5)))])
def test_muscles_get_myosuites_sigmoid_and_the_arm_the_raw_action(action, muscle_ctrl):
  """The controls the physics steps with: MyoSuite's 1/(1 + exp(-5 (a - 0.5))) on the 39 muscles (actuators
  6-44, after the arm mount's 6 position actuators), the raw action on the arm (SPEC §3)."""
  env = make_env(tasks=("airplane-fly1",), num_envs=2)
  env.step(torch.full((2, NU), action))
  ctrl = env.physics.ctrl.numpy()
  np.testing.assert_allclose(ctrl[:, 6:], muscle_ctrl, rtol=1e-6)
  np.testing.assert_array_equal(ctrl[:, :6], action)
  # The muscles' first-order activation moved towards the control, which a muscle given ctrl 0 would not do
  # from act 0.
  assert (env.physics.act.numpy() > 0).all()


def test_reference_frame_is_held_after_the_end():
  """The shortest reference, 60 steps of zero action: the observed errors use frame min(k, N - 1).

  Under MyoSuite's targets the object's target is the reference file's position itself.
  """
  nframe = {t.name: load_reference(reference_path(t)).nframe for t in registry.all_tasks()}
  name = min(nframe, key=nframe.get)
  terms = ("hand_qpos_err", "obj_com_err")
  env = make_env(
    tasks=(name,),
    num_envs=2,
    episode_length=60,
    targets="myosuite",
    observations=obs_lib.ObservationCfg(policy=terms),
    terminations=TerminationCfg(object_fail=10.0, hand_fail=10.0),
  )
  ref = env.scenes[0].reference
  assert ref.nframe == nframe[name] < 60
  cols = offsets(terms)
  zero = torch.zeros(env.num_envs, NU)

  def expected(frame: int) -> tuple[np.ndarray, np.ndarray]:
    qpos = env.physics.qpos.numpy()
    obj = env.physics.xipos[:, env.object_body].numpy()
    return qpos[:, :29] - ref.robot[frame], obj - ref.object[frame, :3]

  def assert_frame(obs: torch.Tensor, frame: int) -> None:
    hand, obj = expected(frame)
    np.testing.assert_allclose(obs[:, cols["hand_qpos_err"]].numpy(), hand, rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(obs[:, cols["obj_com_err"]].numpy(), obj, rtol=1e-5, atol=1e-6)

  assert_frame(env.obs["policy"], 0)
  shifted_differs = False
  for k in range(1, 60):
    result = env.step(zero)
    assert not (result.terminated | result.time_out).any()
    np.testing.assert_array_equal(env.step_count.numpy(), k)
    assert_frame(result.obs["policy"], min(k, ref.nframe - 1))
    hand_next, _ = expected(min(k + 1, ref.nframe - 1))
    shifted_differs |= bool(np.abs(result.obs["policy"][:, cols["hand_qpos_err"]].numpy() - hand_next).max() > 1e-3)
  assert shifted_differs, "consecutive reference frames never differed; the check could not see an off-by-one"
  result = env.step(zero)
  assert result.time_out.all()
  np.testing.assert_array_equal(env.step_count.numpy(), 0)
  np.testing.assert_array_equal(env.physics.qpos.numpy(), pregrasp(env))
  assert_frame(result.obs["policy"], 0)


def test_only_finished_worlds_are_reset():
  """World 1's object is moved 1 m away: it alone terminates and resets; the others match an untouched twin."""
  env, twin = make_env(), make_env()
  gen = torch.Generator().manual_seed(1)
  for _ in range(3):
    actions = random_actions(env, gen)
    env.step(actions)
    twin.step(actions)
  env.physics.qpos[1, 29:32] += 1.0
  env.physics.forward()
  actions = random_actions(env, gen)
  result, twin_result = env.step(actions), twin.step(actions)
  assert not twin_result.terminated.any()
  np.testing.assert_array_equal(result.terminated.numpy(), [False, True, False, False])
  np.testing.assert_array_equal(env.step_count.numpy(), [4, 0, 4, 4])
  assert result.terms["termination"][1] == -2.0
  np.testing.assert_array_equal(env.physics.qpos[1].numpy(), pregrasp(env)[1])
  np.testing.assert_array_equal(env.physics.qvel[1].numpy(), 0.0)
  others = [0, 2, 3]
  for name in ("qpos", "qvel", "act"):
    assert torch.equal(getattr(env.physics, name)[others], getattr(twin.physics, name)[others]), name
  assert torch.equal(result.reward[others], twin_result.reward[others])
  assert torch.equal(result.obs["policy"][others], twin_result.obs["policy"][others])


@pytest.mark.parametrize("backend", ["mujoco", "warp"])
def test_nonfinite_worlds_are_reset_and_counted(backend, tmp_path, monkeypatch):
  """On both backends: MuJoCo C would auto-reset a NaN world to qpos0 and hide it, so the backend disables that."""
  monkeypatch.chdir(tmp_path)  # MuJoCo writes its instability warnings to MUJOCO_LOG.TXT in the working directory.
  env = make_env(backend=backend)
  zero = torch.zeros(env.num_envs, NU)
  for _ in range(2):
    env.step(zero)
  env.physics.qvel[2] = float("nan")
  result = env.step(zero)
  np.testing.assert_array_equal(result.terminated.numpy(), [False, False, True, False])
  assert result.reward[2] == -2.0
  assert all(float(v[2]) == (-2.0 if k == "termination" else 0.0) for k, v in result.terms.items())
  assert torch.isfinite(result.reward).all() and torch.isfinite(result.obs["policy"]).all()
  np.testing.assert_array_equal(env.step_count.numpy(), [3, 3, 0, 3])
  qpos = env.physics.qpos.numpy()
  np.testing.assert_array_equal(qpos[2], pregrasp(env)[2].astype(qpos.dtype))
  assert float(env.nonfinite_total) == 1.0
  metrics = env.pop_metrics()
  assert sum(row["nonfinite"] for row in metrics.values()) == 1.0
  assert metrics[env.task_names[env.world_task_np[2]]]["nonfinite"] == 1.0
  result = env.step(zero)
  assert torch.isfinite(env.physics.qpos).all() and not result.terminated[2]


@pytest.fixture(scope="module")
def mixed_env():
  return make_env(tasks=("pretrain14",), num_envs=16)


def test_mixed_batch_runs_with_random_actions(mixed_env):
  env = mixed_env
  assert env.task_names == tuple(t.name for t in registry.split("pretrain14"))
  assert set(env.world_task_np.tolist()) == set(range(14))
  gen = torch.Generator().manual_seed(2)
  episodes = 0
  for _ in range(100):
    result = env.step(random_actions(env, gen))
    assert torch.isfinite(result.obs["policy"]).all() and torch.isfinite(result.obs["critic"]).all()
    assert torch.isfinite(result.reward).all()
    assert ((result.reward >= -2.0) & (result.reward <= 3.0)).all()
    episodes += int((result.terminated | result.time_out).sum())
  assert episodes >= env.num_envs  # every world times out at step 75 if it was not lost before
  assert float(env.nonfinite_total) == 0.0


def test_rsl_rl_trains_two_iterations(mixed_env, tmp_path):
  class Recording(RslRlVecEnv):
    logs: list

    def step(self, actions):
      out = super().step(actions)
      self.logs.append(out[3].get("log"))
      return out

  vec = Recording(mixed_env, log_interval=8)
  vec.logs = []
  vec.reset()
  # Every world times out at the 5th step of the first iteration, so its report holds every task.
  vec.episode_length_buf = torch.full((mixed_env.num_envs,), mixed_env.cfg.episode_length - 5)
  mlp = {"class_name": "MLPModel", "hidden_dims": [32, 32], "activation": "elu"}
  train_cfg = {
    "num_steps_per_env": 8,
    "save_interval": 100,
    "obs_groups": {"actor": ["policy"], "critic": ["critic"]},
    "logger": "tensorboard",
    "algorithm": {"class_name": "PPO", "num_learning_epochs": 1, "num_mini_batches": 2},
    "actor": {**mlp, "distribution_cfg": {"class_name": "GaussianDistribution", "init_std": 0.5}},
    "critic": mlp,
  }
  torch.manual_seed(0)
  runner = OnPolicyRunner(vec, train_cfg, log_dir=str(tmp_path), device="cpu")
  runner.learn(num_learning_iterations=2)
  assert runner.current_learning_iteration == 1
  assert len(vec.logs) == 16
  reports = [log for log in vec.logs if log is not None]
  assert len(reports) == 2
  for name in mixed_env.task_names:
    assert 0.0 <= reports[0][f"/task/{name}/success"] <= 1.0
    assert reports[0][f"/task/{name}/episode_length"] >= 1.0
  assert list(tmp_path.glob("events.out.tfevents.*")) and (tmp_path / "model_1.pt").exists()


@pytest.mark.parametrize(
  ("ntask", "num_envs", "weights", "expected"),
  [
    (3, 3, (), [0, 1, 2]),
    (2, 6, (), [0, 1, 0, 1, 0, 1]),
    # Shares 3 : 1 of 6 worlds: 4 and 2, interleaved by position (i + 0.5) / count.
    (2, 6, (3.0, 1.0), [0, 1, 0, 0, 1, 0]),
    # 1 + floor((1, 2, 4) / 7 * 5) = (1, 2, 3); the two left go to the largest remainders (tasks 2 and 0).
    (3, 8, (1.0, 2.0, 4.0), [2, 0, 1, 2, 2, 0, 1, 2]),
    # Equal remainders: the extra worlds go to the first tasks.
    (14, 16, (), list(range(14)) + [0, 1]),
  ],
)
def test_assign_worlds_shares(ntask, num_envs, weights, expected):
  np.testing.assert_array_equal(assign_worlds(ntask, num_envs, weights), expected)
  # Grouped: the same shares, each task's worlds in one run.
  np.testing.assert_array_equal(assign_worlds(ntask, num_envs, weights, "grouped"), np.sort(expected))


@pytest.mark.parametrize(
  ("ntask", "num_envs", "weights", "match"),
  [
    (3, 2, (), "smaller than the number of tasks"),
    (2, 4, (1.0,), "one weight per task"),
    (2, 4, (1.0, 0.0), "must be positive"),
    (2, 4, (1.0, -1.0), "must be positive"),
    (2, 4, (1.0, math.nan), "must be positive"),
    (2, 4, (1.0, math.inf), "must be positive"),
  ],
)
def test_assign_worlds_errors(ntask, num_envs, weights, match):
  with pytest.raises(MyoDexError, match=match):
    assign_worlds(ntask, num_envs, weights)
  with pytest.raises(MyoDexError, match="unknown world_order 'sorted'; accepted: interleaved, grouped"):
    assign_worlds(2, 4, (), "sorted")


def test_observation_dims():
  env = make_env(num_envs=3, observations=obs_lib.ObservationCfg(critic_extra=("hand_obj_offset", "lift_state")))
  cfg = env.cfg.observations
  ctx = env._context()
  o = obs_lib.ObsInput(ctx=ctx, obj_pos=ctx.obj_pos, cfg=cfg, vocab_size=env.vocab_size)
  assert {t: obs_lib.TERMS[t](o).shape for t in cfg.policy} == {t: (3, d) for t, d in DIMS.items()}
  assert tuple(cfg.policy) == tuple(DIMS)
  assert env.obs_dims == {"policy": 271, "critic": 271 + 3 + 2}
  assert torch.equal(env.obs["critic"][:, :271], env.obs["policy"])


def test_observation_noise_touches_only_the_object_position():
  """Same actions, noise 0 and 5 mm: the physics is equal; the observations differ by one noise vector n per
  world and step, +n in the object slides and obj_com_err, -n in every lookahead position, nowhere else."""
  clean = make_env(num_envs=3, targets="myosuite")
  noisy = make_env(num_envs=3, targets="myosuite", observations=obs_lib.ObservationCfg(noise_mm=5.0))
  cols = offsets(tuple(DIMS))
  lookahead = cols["target_lookahead"].start
  plus = [cols["qpos"].start + 29 + i for i in range(3)] + [cols["obj_com_err"].start + i for i in range(3)]
  minus = [lookahead + 7 * j + i for j in range(3) for i in range(3)]
  untouched = np.setdiff1d(np.arange(271), plus + minus)
  gen = torch.Generator().manual_seed(3)
  noises = []
  for _ in range(3):
    actions = random_actions(clean, gen)
    a, b = clean.step(actions), noisy.step(actions)
    assert torch.equal(clean.physics.qpos, noisy.physics.qpos)
    diff = (b.obs["policy"] - a.obs["policy"]).numpy()
    n = diff[:, cols["obj_com_err"]]
    np.testing.assert_array_equal(diff[:, untouched], 0.0)
    np.testing.assert_allclose(diff[:, plus], np.tile(n, 2), atol=1e-6)
    np.testing.assert_allclose(diff[:, minus], -np.tile(n, 3), atol=1e-6)
    noises.append(n)
    # Zero noise is the noise-free observation: the object COM from the physics minus the target, under
    # MyoSuite's targets the reference file's position.
    ref = [clean.scenes[t].reference for t in clean.world_task_np]
    target = np.stack([r.object[min(int(k), r.nframe - 1), :3] for r, k in zip(ref, clean.step_count)])
    np.testing.assert_allclose(a.obs["policy"][:, cols["obj_com_err"]].numpy(), clean.physics.xipos[:, clean.object_body].numpy() - target, atol=1e-6)
  noises = np.stack(noises)
  assert 2.5e-3 < noises.std() < 1e-2
  assert np.abs(noises[0] - noises[1]).min() > 0.0


def test_mujoco_fatal_error_in_one_world_resets_that_world(tmp_path, monkeypatch):
  """MuJoCo C can give up on a degenerate state (mju_error raises FatalError); that world is reset and counted."""
  monkeypatch.chdir(tmp_path)
  env = make_env(backend="mujoco")
  zero = torch.zeros(env.num_envs, NU)
  env.step(zero)
  # Every world holds a different task here, so world 1's model is its own.
  doomed = env.physics._models[1]
  assert sum(m is doomed for m in env.physics._models) == 1
  real_step = mujoco.mj_step

  def step(m, d, nstep=1):
    if m is doomed:
      raise mujoco.FatalError("mju_makeFrame: xaxis of contact frame undefined")
    real_step(m, d, nstep=nstep)

  monkeypatch.setattr(mujoco, "mj_step", step)
  result = env.step(zero)
  monkeypatch.setattr(mujoco, "mj_step", real_step)
  np.testing.assert_array_equal(result.terminated.numpy(), [False, True, False, False])
  assert result.reward[1] == -2.0 and torch.isfinite(result.obs["policy"]).all()
  np.testing.assert_array_equal(env.step_count.numpy(), [2, 0, 2, 2])
  qpos = env.physics.qpos.numpy()
  np.testing.assert_array_equal(qpos[1], pregrasp(env)[1].astype(qpos.dtype))
  assert float(env.nonfinite_total) == 1.0
  env.step(zero)
  assert torch.isfinite(env.physics.qpos).all()
