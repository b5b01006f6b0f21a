"""The MyoHand's arm mount: MyoSuite's by default, or with the skin massless and the servos stiffer.

Expected values are MyoSuite's XML (servos kp 175 N/m and 150 N·m/rad, joint damping 20) and MuJoCo C's compile of
the scene as it is (the mount's subtree 81.86 kg, 77.21 kg of it the skin mesh's body `full_body`).
"""

import json
import math
from dataclasses import asdict

import mujoco
import numpy as np
import pytest
import torch

from myodex_warp.analysis.report import load_eval
from myodex_warp.envs.config import EnvCfg
from myodex_warp.envs.myodex_env import MyoDexEnv
from myodex_warp.envs.rsl_rl import RslRlVecEnv
from myodex_warp.errors import MyoDexError
from myodex_warp.sim.mount import MountCfg
from myodex_warp.sim.physics import PhysicsCfg
from myodex_warp.sim.scene import load_task
from myodex_warp.training import rollout
from myodex_warp.training.evaluate import eval_document, load_policy
from myodex_warp.training.finetune import SHIPPED_PRIOR
from myodex_warp.training.runner import env_cfg_from_infos, load_checkpoint

STIFF = MountCfg(skin_mass=False, servo_gain=100.0)
ARM_DOFS = slice(0, 6)


def mount_body(model: mujoco.MjModel) -> int:
  """The first body of the mount, the one ARTx moves."""
  return int(model.jnt_bodyid[model.joint("ARTx").id])


def test_the_default_mount_is_myosuites():
  model = load_task("hammer-use1").model
  np.testing.assert_array_equal(model.actuator_gainprm[:6, 0], [175, 175, 175, 150, 150, 150])
  np.testing.assert_array_equal(model.actuator_biasprm[:6, 1], [-175, -175, -175, -150, -150, -150])
  np.testing.assert_array_equal(model.dof_damping[ARM_DOFS], 20.0)
  assert model.body_subtreemass[mount_body(model)] == pytest.approx(81.86, abs=0.01)
  assert model.body_mass[model.body("full_body").id] == pytest.approx(77.21, abs=0.01)


def test_massless_skin_and_stiff_servos_change_the_mount_alone():
  default, stiff = load_task("hammer-use1").model, load_task("hammer-use1", mount=STIFF).model
  # The scene's compiler bounds every body's mass below by 0.001 kg, as it does the mount's phantom bodies.
  assert stiff.body_mass[stiff.body("full_body").id] == 0.001
  # The arm and hand that remain: 81.86 - 77.21 kg.
  assert stiff.body_subtreemass[mount_body(stiff)] == pytest.approx(4.65, abs=0.01)
  np.testing.assert_array_equal(stiff.actuator_gainprm[:6, 0], [17500, 17500, 17500, 15000, 15000, 15000])
  np.testing.assert_array_equal(stiff.actuator_biasprm[:6, 1], [-17500, -17500, -17500, -15000, -15000, -15000])
  np.testing.assert_allclose(stiff.dof_damping[ARM_DOFS], 200.0)
  # The muscles, the hand's joints and the object are MyoSuite's.
  np.testing.assert_array_equal(stiff.actuator_gainprm[6:], default.actuator_gainprm[6:])
  np.testing.assert_array_equal(stiff.dof_damping[6:], default.dof_damping[6:])
  hand = np.arange(stiff.nbody) != stiff.body("full_body").id
  np.testing.assert_array_equal(stiff.body_mass[hand], default.body_mass[hand])


def _wrist_lag(mount: MountCfg, name: str = "hammer-use1") -> float:
  """Mean distance (m) of the lunate from its reference position over control steps 20-60, with the arm's
  controls at the reference's arm pose (from the pre-grasp's frame on) and the muscles off, on MuJoCo C."""
  scene = load_task(name, mount=mount)
  model, frames = scene.model, scene.reference_qpos
  data, reference = mujoco.MjData(model), mujoco.MjData(model)
  data.qpos[:] = scene.qpos_init
  lunate = model.body("lunate").id
  lags = []
  for t in range(60):
    frame = frames[max(t + 1, scene.pregrasp_frame)]
    data.ctrl[:6], data.ctrl[6:] = frame[:6], 0.0
    mujoco.mj_step(model, data, nstep=10)
    reference.qpos[:] = frame
    mujoco.mj_kinematics(model, reference)
    lags.append(np.linalg.norm(data.xipos[lunate] - reference.xipos[lunate]))
  return float(np.mean(lags[20:]))


def test_the_stiff_light_mount_carries_the_wrist_along_the_reference():
  # MyoSuite's mount trails by about 10 cm on this task (docs/training.md), the stiff light mount by about 1.
  assert _wrist_lag(MountCfg()) > 0.08
  assert _wrist_lag(STIFF) < 0.02


def test_a_checkpoint_records_its_mount_and_its_evaluation_steps_it(tmp_path):
  cfg = EnvCfg(tasks=("hammer-use1",), num_envs=2, mount=STIFF, physics=PhysicsCfg(backend="mujoco", nthread=1))
  env = MyoDexEnv(cfg)
  assert env.model.actuator_gainprm[0, 0] == 17500.0
  assert all(s.mount == STIFF for s in env.scenes)
  infos = {"env": json.loads(json.dumps(asdict(cfg))), "samples": 0, "iteration": 0}
  assert env_cfg_from_infos(infos).mount == STIFF
  metrics = {"hammer-use1": {"success": 0.5, "error": 0.02, "orientation": 0.3, "lifted": 0.5, "episodes": 2}}
  doc = eval_document("model.pt", infos, "expert", "stiff", 2, 0.0, cfg, metrics)
  assert doc["mount"] == {"skin_mass": False, "servo_gain": 100.0}
  path = tmp_path / "eval.json"
  path.write_text(json.dumps(doc))
  assert load_eval(path)["mount"] == {"skin_mass": False, "servo_gain": 100.0}
  path.write_text(json.dumps({**doc, "mount": {"skin_mass": True, "servo_gain": -2.0}}))
  with pytest.raises(MyoDexError, match=r"'mount' .* is not an arm mount .*servo_gain is -2.0"):
    load_eval(path)


def test_a_checkpoint_from_before_the_option_gets_myosuites_mount():
  infos = {"env": {k: v for k, v in asdict(EnvCfg(tasks=("hammer-use1",))).items() if k != "mount"}}
  assert env_cfg_from_infos(infos).mount == MountCfg()


@pytest.mark.parametrize("gain", [0.0, -1.0, math.nan, math.inf])
def test_a_servo_gain_that_is_not_a_positive_factor_is_refused(gain):
  with pytest.raises(MyoDexError, match=rf"mount.servo_gain is {gain!r}; give a positive factor"):
    MountCfg(servo_gain=gain)


def test_the_adroit_tasks_refuse_another_mount():
  with pytest.raises(MyoDexError, match=r"the adroit tasks take the defaults"):
    load_task("adroit/airplane-fly1", mount=MountCfg(servo_gain=2.0))
  with pytest.raises(MyoDexError, match=r"the adroit tasks take the defaults"):
    MyoDexEnv(EnvCfg(tasks=("adroit/airplane-fly1",), num_envs=1, mount=MountCfg(skin_mass=False)))


def test_the_mount_is_named_in_a_few_words():
  assert MountCfg().describe() == "MyoSuite"
  assert STIFF.describe() == "massless skin, servos x100"
  assert MountCfg(servo_gain=30).describe() == "servos x30"


def _stiff_residual_checkpoint(tmp_path) -> str:
  """The shipped prior's weights under infos that say it was trained on the stiff mount with the residual arm."""
  data = load_checkpoint(SHIPPED_PRIOR)
  data["infos"]["env"] = {**data["infos"]["env"], "mount": asdict(STIFF), "actions": {"arm": "residual", "arm_scale": 0.2}}
  path = tmp_path / "stiff.pt"
  torch.save(data, path)
  return str(path)


def test_a_rollout_of_a_checkpoint_steps_its_mount_as_its_evaluation_does(tmp_path):
  checkpoint = _stiff_residual_checkpoint(tmp_path)
  args = rollout.RolloutArgs(task="hammer-use1", steps=5, num_envs=2, physics="mujoco", policy=checkpoint, out=str(tmp_path / "r.npz"))
  env = rollout.rollout_env(args, 2, args.policy_name)
  np.testing.assert_array_equal(env.model.actuator_gainprm[:6, 0], [17500, 17500, 17500, 15000, 15000, 15000])
  recorded = np.load(rollout.main(args))
  # The same five steps as evaluation takes them: its env, its actor's mean actions.
  data = load_checkpoint(checkpoint)
  eval_env = MyoDexEnv(env_cfg_from_infos(data["infos"], tasks=("hammer-use1",), num_envs=2, physics=PhysicsCfg(backend="mujoco")))
  actor = load_policy(data, eval_env, checkpoint)
  vec = RslRlVecEnv(eval_env)
  obs = vec.reset()
  qpos = []
  with torch.inference_mode():
    for _ in range(5):
      obs, _, _, _ = vec.step(actor(obs))
      qpos.append(eval_env.physics.qpos.cpu().numpy().copy())
  np.testing.assert_allclose(recorded["qpos"], np.stack(qpos), atol=1e-9)


def test_a_checkpoint_refuses_an_env_on_another_mount(tmp_path):
  checkpoint = _stiff_residual_checkpoint(tmp_path)
  env = rollout.rollout_env(rollout.RolloutEnvArgs(task="hammer-use1", physics="mujoco"), 2)
  with pytest.raises(MyoDexError, match=r"trained on the arm mount .*servo_gain=100.0.* and the env has .*servo_gain=1.0"):
    rollout.make_policy(env, checkpoint)
