"""The object's targets (SPEC §3, `EnvCfg.targets`): a perfect replay of every MyoDM reference succeeds under
`reachable` and fails under MyoSuite 2.12.2's literal comparison, which is why `reachable` is the default.

The replayed states are built here with MuJoCo C alone: each frame's hand and object pose written into qpos,
forward kinematics, the COM read from `xipos`. The env's own step context and episode metrics then score them.
"""

import mujoco
import numpy as np
import pytest
import torch

from myodex_warp.envs.config import EnvCfg
from myodex_warp.envs.myodex_env import MyoDexEnv
from myodex_warp.errors import MyoDexError
from myodex_warp.mdp.context import TaskTable, step_context
from myodex_warp.mdp.metrics import EpisodeMetrics
from myodex_warp.sim.physics import PhysicsCfg
from myodex_warp.sim.scene import load_task
from myodex_warp.tasks import registry
from myodex_warp.tasks.reference import quat2euler

EPISODE = 75


def replayed_states(scene) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
  """qpos (75, nq), xipos (75, nbody, 3) and ximat (75, nbody, 3, 3) after control steps 1..75 of a perfect
  kinematic replay: at step k the joints hold frame min(k, N - 1) of the reference."""
  model, ref = scene.model, scene.reference
  data = mujoco.MjData(model)
  qpos, xipos, ximat = [], [], []
  for k in range(1, EPISODE + 1):
    f = min(k, ref.nframe - 1)
    data.qpos[:] = model.qpos0
    data.qpos[:29] = ref.robot[f]
    data.qpos[29:32] = ref.object[f, :3]
    data.qpos[32:35] = quat2euler(ref.object[f, 3:])
    mujoco.mj_kinematics(model, data)
    qpos.append(data.qpos.copy())
    xipos.append(data.xipos.copy())
    ximat.append(data.ximat.reshape(-1, 3, 3).copy())
  return np.stack(qpos), np.stack(xipos), np.stack(ximat)


def replay_metrics(scene, states, targets: str) -> dict[str, float]:
  """S, E, O of the replay as the env scores an episode: its step context and episode metrics, step by step."""
  table = TaskTable.build([scene], (scene.name,), "cpu", targets)
  metrics = EpisodeMetrics(1, 1, EPISODE, "cpu")
  task, valid = torch.zeros(1, dtype=torch.long), torch.ones(1, dtype=torch.bool)
  max_error = 0.0
  for k, (qpos, xipos, ximat) in enumerate(zip(*(torch.tensor(x[:, None]) for x in states)), start=1):
    ctx = step_context(table, task, torch.tensor([k]), qpos, torch.zeros_like(qpos), torch.zeros(1, 39), xipos, ximat, scene.object_body, scene.wrist_body)
    metrics.accumulate(ctx, valid)
    max_error = max(max_error, float(ctx.pos_err[0]))
  metrics.finish(valid, task, ~valid)
  row = metrics.pop((scene.name,))[scene.name]
  return {"success": row["success"], "error": row["error"], "max_error": max_error, "orientation": row["orientation"]}


def test_a_perfect_replay_succeeds_under_reachable_targets_and_fails_under_myosuites():
  """All 90 tasks. Under `reachable`, S = 1, E < 1e-4 m and O < 1e-3 rad; under `myosuite`, S = 0 and E 12-55 mm
  (the 14 pretraining tasks 28-45 mm), and O above 0.1 rad on 88 tasks, measured 2026-12-17: there the object
  term exp(-50 (E + 0.1 O/π)) stays below 0.55 for a perfect tracker."""
  pretrain = {t.name for t in registry.split("pretrain14")}
  wrong_orientation = 0
  worst = {"myosuite_min": 1.0, "pretrain_min": 1.0, "pretrain_max": 0.0}
  for task in registry.split("all90"):
    scene = load_task(task.name)
    states = replayed_states(scene)
    reach = replay_metrics(scene, states, "reachable")
    assert reach["success"] == 1.0 and reach["max_error"] < 1e-4, (task.name, reach)
    assert reach["orientation"] < 1e-3, (task.name, reach)
    literal = replay_metrics(scene, states, "myosuite")
    assert literal["success"] == 0.0, (task.name, literal)
    # MyoSuite compares the inertial frame's orientation with the body frame's, which the object's inertia
    # rotates away from it on all but two objects' tasks.
    wrong_orientation += literal["orientation"] > 0.1
    worst["myosuite_min"] = min(worst["myosuite_min"], literal["error"])
    if task.name in pretrain:
      worst["pretrain_min"] = min(worst["pretrain_min"], literal["error"])
      worst["pretrain_max"] = max(worst["pretrain_max"], literal["error"])
  assert wrong_orientation == 88
  assert 0.012 < worst["myosuite_min"] < 0.013, worst
  assert 0.028 < worst["pretrain_min"] and worst["pretrain_max"] < 0.045, worst


@pytest.mark.parametrize("targets", ["reachable", "myosuite"])
def test_the_env_reads_the_targets_it_is_configured_with(targets):
  """The first observation's target: MyoSuite's joint-space pose, or the inertial frame MuJoCo puts there."""
  env = MyoDexEnv(EnvCfg(tasks=("hammer-use1", "cup-drink1"), num_envs=2, targets=targets, physics=PhysicsCfg(backend="mujoco", nthread=1)))
  ctx = env._reset_ctx
  for w, name in enumerate(env.task_names):
    scene = load_task(name)
    ref = scene.reference
    if targets == "myosuite":
      position, quat = ref.object[0, :3], ref.object[0, 3:]
    else:
      data = mujoco.MjData(scene.model)
      data.qpos[29:32] = ref.object[0, :3]
      data.qpos[32:35] = quat2euler(ref.object[0, 3:])
      mujoco.mj_kinematics(scene.model, data)
      position, quat = data.xipos[scene.object_body], np.empty(4)
      mujoco.mju_mat2Quat(quat, data.ximat[scene.object_body])
    np.testing.assert_allclose(ctx.target_pos[w].numpy(), position, atol=1e-6)
    # One orientation, whichever sign the quaternion carries.
    assert abs(float(np.dot(ctx.target_quat[w].numpy(), quat))) > 1 - 1e-6
  # MyoSuite's observation of the object's error (after qpos, qvel, the hand's error and the placeholder).
  obs_err = env.obs["policy"][:, 35 + 35 + 29 + 1 : 35 + 35 + 29 + 1 + 3]
  np.testing.assert_allclose(obs_err.numpy(), (ctx.obj_pos - ctx.target_pos).numpy(), atol=1e-6)


def test_unknown_targets_are_refused_with_the_accepted_values():
  with pytest.raises(MyoDexError, match=r"unknown targets 'com'; accepted: myosuite, reachable"):
    MyoDexEnv(EnvCfg(tasks=("cup-drink1",), num_envs=1, targets="com"))
