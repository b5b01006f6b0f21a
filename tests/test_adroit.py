"""The Adroit tasks: TCDM's scenes, splits and task definition, on both physics backends.

The references are independent of the code under test: TCDM's own scene assembly (dm_control's `mjcf.attach`,
recorded once in `tests/data/tcdm_assembly.json`), the vendored XMLs and trajectory files read here directly,
plain MuJoCo C stepped as TCDM steps, and NumPy implementations of TCDM's definitions (`reference_code/`:
`control.py`'s action mapping, `physics.py`'s bias compensation, `rewards.py`'s ObjectMimic and error tracker).
Physics runs on MuJoCo C but for the MuJoCo Warp comparison (Warp's CPU device: with a cold kernel cache its
first run compiles the Adroit's solver kernels, about 2 minutes on two cores; 20 s warm).
"""

import json
import math
import shutil
import xml.etree.ElementTree as ET
from pathlib import Path

import mujoco
import numpy as np
import pytest
import torch

from myodex_warp import cli
from myodex_warp.envs.config import EnvCfg, adroit_env_cfg, env_cfg
from myodex_warp.envs.myodex_env import MyoDexEnv
from myodex_warp.errors import MyoDexError
from myodex_warp.mdp.rewards import compute_rewards
from myodex_warp.mdp.terminations import TerminationCfg
from myodex_warp.sim import adroit
from myodex_warp.sim import mixed as mixed_lib
from myodex_warp.sim.physics import MujocoPhysics, PhysicsCfg, WarpPhysics
from myodex_warp.sim.scene import load_task
from myodex_warp.tasks import registry
from myodex_warp.training.config import parse_cli
from myodex_warp.training.learners import LearnersCfg

ASSEMBLY = json.loads((Path(__file__).parent / "data" / "tcdm_assembly.json").read_text())["scenes"]
TRAJECTORIES = adroit.ASSETS_DIR / "trajectories"
NROBOT = 30
# MyoDex's 14 pretraining tasks (paper Table A.2), which TCDM holds under the same names.
PRETRAIN14 = (
  "stamp-stamp1", "banana-pass1", "cup-drink1", "mug-drink3", "alarmclock-see1", "train-play1", "scissors-use1",
  "wineglass-drink2", "hammer-use1", "wineglass-toast1", "cup-pour1", "waterbottle-shake1", "airplane-fly1", "airplane-pass1",
)  # fmt: skip


def trajectory(task: str) -> dict:
  """TCDM's trajectory file of `task`, read with NumPy alone."""
  with np.load(TRAJECTORIES / registry.get_task(task).reference, allow_pickle=True) as npz:
    raw = {k: npz[k] for k in npz.files}
  raw["s_0"] = raw["s_0"][()]
  return raw


def ctrlrange_of_xml() -> np.ndarray:
  """(30, 2) the servos' ctrlrange as TCDM's actuators.xml writes them, in its order."""
  root = ET.parse(adroit.ASSETS_DIR / "robots" / "adroit" / "actuators.xml").getroot()
  return np.array([[float(x) for x in a.get("ctrlrange").split()] for a in root.iter("position")])


def make_env(tasks, num_envs, **overrides) -> MyoDexEnv:
  return MyoDexEnv(env_cfg(tasks=tuple(tasks), num_envs=num_envs, physics=PhysicsCfg(backend="mujoco", nthread=2), **overrides))


def quat_mul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
  w1, x1, y1, z1 = a
  w2, x2, y2, z2 = b
  return np.array([w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2, w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2, w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2, w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2])


def tcdm_rotation_distance(q1: np.ndarray, q2: np.ndarray) -> float:
  """TCDM's `motion_util.rotation_distance`: |angle| of to_quat(q2) * to_quat(q1).inverse (pyquaternion), the
  angle 2 atan2(|v|, w) wrapped to (-π, π]."""
  q1, q2 = q1 / np.linalg.norm(q1), q2 / np.linalg.norm(q2)
  delta = quat_mul(q2, q1 * np.array([1.0, -1.0, -1.0, -1.0]))
  delta = delta / np.linalg.norm(delta)
  theta = ((2.0 * math.atan2(np.linalg.norm(delta[1:]), delta[0]) + math.pi) % (2.0 * math.pi)) - math.pi
  return abs(math.pi if theta == -math.pi else theta)


def tcdm_success(values: np.ndarray, targets: np.ndarray) -> float:
  """TCDM's `_ErrorTracker.success` after `values` (the COM after each control step) were appended: it fills
  its array from each appended value onwards and ignores appends beyond its F - 1 targets."""
  held = np.zeros_like(targets)
  for i, v in enumerate(values[: len(targets)]):
    held[i:] = v
  return float(np.mean(np.linalg.norm(held - targets, axis=-1) <= 0.01))


# Scenes -------------------------------------------------------------------------------------------------------


@pytest.mark.parametrize("task", registry.all_tasks("adroit"), ids=lambda t: t.name)
def test_every_adroit_task_compiles_with_tcdms_dimensions(task):
  scene = load_task(task)
  m = scene.model
  dims = {"adroit/door-open": 32, "adroit/hammer-strike": 37}.get(task.name, 36)
  assert (m.nq, m.nv, m.nu, m.na) == (dims, dims, 30, 0)
  assert m.opt.timestep == (0.002 if task.name == "adroit/hammer-strike" else 0.004)
  assert (m.opt.iterations, m.opt.noslip_iterations) == (20, 20)
  raw = trajectory(task.name)
  for key in ("motion_planned", "initialized"):
    assert raw["s_0"][key]["position"].shape == (m.nq,) and raw["s_0"][key]["velocity"].shape == (m.nv,)
  np.testing.assert_array_equal(scene.qpos_init, raw["s_0"]["motion_planned"]["position"])
  np.testing.assert_array_equal(scene.qvel_init, raw["s_0"]["motion_planned"]["velocity"])
  assert scene.episode_length == int(raw["length"]) - 1 and scene.success_frames == len(raw["object_translation"]) - 1
  np.testing.assert_array_equal(m.actuator_ctrlrange, ctrlrange_of_xml())


@pytest.mark.parametrize("name", sorted(ASSEMBLY))
def test_scenes_equal_tcdms_own_assembly(name):
  """Sizes, masses and 20 control steps as TCDM steps them (plain MuJoCo C here) against TCDM's dm_control
  assembly: the MjSpec composition builds TCDM's model."""
  expected = ASSEMBLY[name]
  scene = load_task(name)
  m = scene.model
  assert (m.nq, m.nv, m.nu, m.ngeom, m.ntendon, m.npair, m.opt.timestep) == tuple(
    expected[k] for k in ("nq", "nv", "nu", "ngeom", "ntendon", "npair", "timestep")
  )
  assert m.body_mass.sum() == pytest.approx(expected["total_mass"], rel=1e-12)
  assert m.body_mass[scene.object_body] == pytest.approx(expected["target_body_mass"], rel=1e-12)
  d = mujoco.MjData(m)
  d.qpos[:], d.qvel[:] = scene.qpos_init, scene.qvel_init
  mujoco.mj_forward(m, d)
  rng = np.random.default_rng(0)
  low, high = m.actuator_ctrlrange.T
  for _ in range(20):
    d.ctrl[:] = (low + high) / 2 + rng.uniform(-1, 1, 30) * (high - low) / 2
    d.qfrc_applied[:NROBOT] = d.qfrc_bias[:NROBOT]
    mujoco.mj_step(m, d, 10)
    mujoco.mj_forward(m, d)
  np.testing.assert_allclose(d.qpos, expected["qpos_20"], rtol=0, atol=1e-9)


def test_object_meshes_are_tcdms(tmp_path):
  """The cached object_sim meshes hash as TCDM's (object_sim 87cd8dd), and a changed one is refused."""
  from myodex_warp.sim import assets

  manifest = json.loads((adroit.ASSETS_DIR / "manifest.json").read_text())["object_meshes"]
  assert len(manifest) == 245
  cached = assets.myosuite_dir() / "simhive" / "object_sim"
  for mesh in ("airplane/contact0.stl", "wineglass/wineglass.stl", "stanfordbunny/contact3.stl"):
    assert assets.sha256_of(cached / mesh) == manifest[mesh]
  root = tmp_path / "cache" / "myosuite-2.12.2"
  shutil.copytree(cached / "airplane", root / "myosuite" / "simhive" / "object_sim" / "airplane")
  (root / "COMPLETE").touch()
  adroit.scene_spec("airplane", tmp_path / "cache").compile()
  with open(root / "myosuite" / "simhive" / "object_sim" / "airplane" / "contact3.stl", "r+b") as f:
    f.seek(100)
    f.write(b"\x01")
  with pytest.raises(MyoDexError, match="contact3.stl is missing or differs from TCDM's"):
    adroit.scene_spec("airplane", tmp_path / "cache")


# Tasks as data ------------------------------------------------------------------------------------------------


def test_adroit_family_and_splits():
  tasks = registry.all_tasks("adroit")
  stems = sorted(p.stem for p in TRAJECTORIES.glob("*.npz"))
  assert len(tasks) == len(stems) == 43
  # TCDM's names are its file stems with the first underscore a dash.
  assert sorted(t.name for t in tasks) == sorted("adroit/" + s.replace("_", "-", 1) for s in stems)
  assert all(t.family == "adroit" and t.robot == "adroit" for t in tasks)
  pre = [t.name for t in registry.split("adroit_pretrain14")]
  assert pre == [f"adroit/{n}" for n in PRETRAIN14]
  unseen = {t.name for t in registry.split("adroit_unseen")}
  assert len(unseen) == 29 and not unseen & set(pre) and unseen | set(pre) == {t.name for t in tasks}
  assert {t.name for t in registry.split("adroit_unseen27")} == unseen - {"adroit/door-open", "adroit/hammer-strike"}
  assert registry.split_names() == ("pretrain14", "heldout43", "paper57", "all90")
  assert registry.get_task("cup-drink1").family == "myodm" and registry.get_task("adroit/cup-drink1").object == "cup"


def test_myodex_tasks_lists_a_split(capsys):
  cli.main(["tasks", "--split", "adroit_unseen", "--json"])
  records = json.loads(capsys.readouterr().out)
  assert len(records) == 29 and records[0]["name"] == "adroit/headphones-pass1" and records[0]["frames"] == 86


def test_a_batch_holds_one_family():
  with pytest.raises(MyoDexError, match=r"2 families \(cup-drink1 \(myodm\), adroit/cup-drink1 \(adroit\)\)"):
    make_env(("cup-drink1", "adroit/cup-drink1"), 2)
  with pytest.raises(MyoDexError, match=r"differ in layout \(airplane \(nq 36, nbody 44\), door \(nq 32"):
    make_env(("adroit/airplane-fly1", "adroit/door-open"), 2)
  with pytest.raises(MyoDexError, match="lack"):
    make_env(("adroit/cup-drink1",), 1, reference_starts=0.5)


def test_family_defaults_and_the_command_line():
  cfg = parse_cli(("pretrain14",), "prior", ["--env.tasks", "adroit_pretrain14", "--device", "cpu", "--runner.max-samples", "20000"])
  assert cfg.env == dataclasses_replace(adroit_env_cfg(), num_envs=32, device="cpu")
  assert cfg.env.rewards.weights == {"object_mimic": 10.0, "lift_bonus": 2.5} and cfg.env.episode_length == 0
  assert (cfg.env.targets, cfg.env.terminations.hand_fail, cfg.env.observations.vocabulary) == ("tcdm", 0.0, "adroit43")
  learners = parse_cli(("pretrain14",), "expert", ["--learners", "adroit_unseen27=prior.pt"], cfg_type=LearnersCfg)
  assert learners.env.targets == "tcdm" and learners.learners == ("adroit_unseen27=prior.pt",)
  # MyoDM's defaults are EnvCfg's, unchanged.
  assert parse_cli(("pretrain14",), "prior", []).env == dataclasses_replace(EnvCfg(), num_envs=32, device="cpu")


def dataclasses_replace(cfg, **changes):
  import dataclasses

  return dataclasses.replace(cfg, **changes)


# TCDM's task terms --------------------------------------------------------------------------------------------


def test_actions_map_to_mid_plus_halfrange():
  env = make_env(("adroit/airplane-fly1",), 3)
  actions = torch.tensor(np.random.default_rng(1).uniform(-1.5, 1.5, (3, 30)), dtype=torch.float32)
  low, high = ctrlrange_of_xml().T
  expected = np.clip(actions.numpy().astype(np.float64), -1, 1) * (high - low) / 2 + (high + low) / 2
  np.testing.assert_allclose(env.actions_to_ctrl(actions).numpy(), expected, atol=1e-6)
  with pytest.raises(MyoDexError, match=r"expected \(3, 30\)"):
    env.step(torch.zeros(3, 45))


def test_bias_compensation_is_tcdms():
  """One control step on the MuJoCo C backend against MuJoCo C stepped by hand: from TCDM's moving start with
  qfrc_applied[:30] = qfrc_bias[:30] of the start (TCDM's `set_control`), bit for bit; and from a start at rest,
  where the bias is gravity alone, with the hand's gravity Σ J_b^T m_b (−g) over its bodies computed here."""
  scene = load_task("adroit/cup-drink1")
  m = scene.model
  mixed = mixed_lib.build_mixed(("cup",), np.zeros(2, dtype=int), family="adroit")
  assert mixed.bias_dofs == NROBOT
  physics = MujocoPhysics(mixed, "cpu", PhysicsCfg(backend="mujoco", nthread=1))
  at_rest = trajectory("adroit/cup-drink1")["s_0"]["initialized"]
  qpos = np.stack([scene.qpos_init, at_rest["position"]])
  qvel = np.stack([scene.qvel_init, at_rest["velocity"]])
  assert not qvel[1].any() and np.abs(qvel[0]).max() > 0.5
  ctrl = np.random.default_rng(2).uniform(*m.actuator_ctrlrange.T, size=(2, 30))
  physics.set_state(torch.ones(2, dtype=torch.bool), torch.tensor(qpos), torch.tensor(qvel))
  physics.ctrl.copy_(torch.tensor(ctrl))
  physics.step()

  def by_hand(w: int, applied) -> np.ndarray:
    d = mujoco.MjData(m)
    d.qpos[:], d.qvel[:], d.ctrl[:] = qpos[w], qvel[w], ctrl[w]
    mujoco.mj_forward(m, d)
    d.qfrc_applied[:NROBOT] = applied(d)
    mujoco.mj_step(m, d, 10)
    return d.qpos

  def gravity(d: mujoco.MjData) -> np.ndarray:
    force = np.zeros(m.nv)
    jac = np.zeros((3, m.nv))
    for b in range(m.nbody):
      if m.body(b).name.startswith("adroit/"):
        mujoco.mj_jacBodyCom(m, d, jac, None, b)
        force += jac.T @ (-m.body_mass[b] * m.opt.gravity)
    return force[:NROBOT]

  np.testing.assert_array_equal(physics.qpos[0].numpy(), by_hand(0, lambda d: d.qfrc_bias[:NROBOT]))
  np.testing.assert_allclose(physics.qpos[1].numpy(), by_hand(1, gravity), rtol=0, atol=1e-9)
  # TCDM's compensation is its bias force, Coriolis included: gravity alone, or none, steps elsewhere.
  assert np.abs(physics.qpos[0].numpy() - by_hand(0, gravity)).max() > 1e-4
  assert np.abs(physics.qpos[1].numpy() - by_hand(1, lambda d: 0.0)).max() > 1e-3


def object_mimic_by_hand(task: str, qpos: np.ndarray, k: int) -> tuple[float, float]:
  """TCDM's ObjectMimic reward and lift bonus of state `qpos` at control step k: COM and xquat of the object body
  by MuJoCo C, target and lift height (the start's COM + 2 cm) from the trajectory file."""
  m, raw = load_task(task).model, trajectory(task)
  body = m.body(f"{registry.get_task(task).object}/object").id
  d = mujoco.MjData(m)
  d.qpos[:] = raw["s_0"]["motion_planned"]["position"]
  mujoco.mj_kinematics(m, d)
  lift_z = d.xipos[body, 2] + 0.02
  d.qpos[:] = qpos
  mujoco.mj_kinematics(m, d)
  com, target_pos = d.xipos[body], raw["object_translation"][k]
  error = np.linalg.norm(target_pos - com) + 0.1 * tcdm_rotation_distance(d.xquat[body], raw["object_orientation"][k]) / np.pi
  bonus = float(target_pos[2] >= lift_z and com[2] >= lift_z)
  return 10.0 * np.exp(-50.0 * error) + 2.5 * bonus, bonus


def test_reward_is_tcdms_object_mimic():
  """The env's reward after each of 30 steps, and at a state lifted to the highest target, against TCDM's
  ObjectMimic computed by hand (`object_mimic_by_hand`)."""
  tasks = ("adroit/airplane-fly1", "adroit/cup-drink1")
  env = make_env(tasks, 2, terminations=TerminationCfg(object_fail=10.0, hand_fail=0.0))
  gen = torch.Generator().manual_seed(3)
  for k in range(1, 30):
    result = env.step(torch.rand(2, 30, generator=gen) * 0.6 - 0.3)
    for w, task in enumerate(tasks):
      expected, _ = object_mimic_by_hand(task, env.physics.qpos[w].numpy(), k)
      assert result.reward[w].item() == pytest.approx(expected, rel=1e-5, abs=1e-6)
  # The object put at its highest target, where the lift bonus is paid, and turned about its z hinge to where
  # its inertial frame's quaternion (w >= 0) and the target's lie in opposite hemispheres: there MyoSuite's
  # rotation distance (2 atan2(|v|, w) of their difference) goes the long way round, TCDM's does not.
  qpos = env.physics.qpos.clone()
  frames = [int(np.argmax(trajectory(t)["object_translation"][:, 2])) for t in tasks]
  for w, (task, k) in enumerate(zip(tasks, frames)):
    m = load_task(task).model
    body = m.body(f"{registry.get_task(task).object}/object").id
    target = quat_mul(trajectory(task)["object_orientation"][k], m.body_iquat[body])
    d = mujoco.MjData(m)
    for turn in np.linspace(-3.0, 3.0, 25):
      d.qpos[:] = qpos[w].numpy()
      d.qpos[NROBOT + 5] += turn
      mujoco.mj_kinematics(m, d)
      inertial = np.zeros(4)
      mujoco.mju_mat2Quat(inertial, d.ximat[body])
      if np.dot(inertial * np.sign(inertial[0]), target) < -0.1:
        break
    else:
      raise AssertionError(f"no turn of {task}'s object puts its quaternion opposite the target's")
    d.qpos[NROBOT : NROBOT + 3] += trajectory(task)["object_translation"][k] + [0.0, 0.0, 0.002] - d.xipos[body]
    qpos[w] = torch.tensor(d.qpos)
  env.physics.set_state(torch.ones(2, dtype=torch.bool), qpos, torch.zeros_like(qpos))
  env.step_count = torch.tensor(frames)
  ctx = env._context()
  reward, terms = compute_rewards(env.cfg.rewards, ctx, torch.zeros(2, dtype=torch.bool))
  for w, (task, k) in enumerate(zip(tasks, frames)):
    expected, bonus = object_mimic_by_hand(task, qpos[w].numpy(), k)
    assert bonus == 1.0 and terms["lift_bonus"][w].item() == 2.5
    assert reward[w].item() == pytest.approx(expected, rel=1e-5)


def test_success_and_episode_ends_are_tcdms():
  """obj_success of TCDM's tracker (F - 1 frames, the last COM held) and its ends: 0.25 m from the target, or
  L - 1 steps, on lift tasks whose L is shorter than their frames. Half the worlds hold the start pose (TCDM's
  zero action) and run to the end, half act at random and are lost early."""
  tasks = ("adroit/waterbottle-lift", "adroit/duck-lift", "adroit/alarmclock-lift", "adroit/mug-drink3")
  env = make_env(tasks, 8)
  low, high = ctrlrange_of_xml().T
  hold = torch.tensor((2.0 * env.physics.qpos[:, :NROBOT].numpy() - low - high) / (high - low), dtype=torch.float32)
  gen = torch.Generator().manual_seed(4)
  raws = [trajectory(t) for t in tasks]
  values = [[] for _ in range(8)]
  ends = {}
  for k in range(1, 80):
    actions = torch.where(torch.arange(8)[:, None] < 4, hold, torch.rand(8, 30, generator=gen) * 2.0 - 1.0)
    result = env.step(actions)
    finished = env.metrics.finished()
    for w in range(8):
      if w in ends:
        continue
      raw = raws[env.world_task_np[w]]
      com = result.ctx.obj_pos[w].numpy().astype(np.float64)
      values[w].append(com)
      lost = np.sum(np.square(com - raw["object_translation"][k])) >= 0.25**2
      assert bool(result.terminated[w]) == lost
      assert bool(result.time_out[w]) == (not lost and k == int(raw["length"]) - 1)
      if result.terminated[w] or result.time_out[w]:
        ends[w] = (k, bool(result.time_out[w]))
        expected = tcdm_success(np.array(values[w]), raw["object_translation"][1:])
        assert finished["success"][w].item() == pytest.approx(expected, abs=1e-6)
  # The lift tasks held still run out their L - 1 steps (19, 20, 24), the others are lost.
  assert len(ends) == 8 and {k for k, out in ends.values() if out} == {19, 20, 24}


def test_obj_success_holds_the_last_position():
  """The success of episodes whose COM is put on a chosen path, against TCDM's tracker: duck-lift's episode ends
  at its L - 1 = 20 steps and its 37 frames' last 17 are scored with the last COM, which sits on frame 20's target;
  a second world's episode stops at step 9."""
  env = make_env(("adroit/duck-lift",), 2)
  targets = trajectory("adroit/duck-lift")["object_translation"]
  # On the target at even steps, 2 cm beside it at odd ones, exactly on it at the last step.
  path = targets + np.where(np.arange(len(targets)) % 2 == 1, 0.02, 0.0)[:, None] * np.array([1.0, 0.0, 0.0])
  path[20] = targets[20]
  ends = (20, 9)
  qpos = env.physics.qpos.clone()
  for k in range(1, 21):
    for w in range(2):
      qpos[w, NROBOT : NROBOT + 3] += torch.tensor(path[min(k, ends[w])]) - env.physics.xipos[w, env.object_body]
      env.physics.set_state(torch.tensor([w == 0, w == 1]), qpos, torch.zeros_like(qpos))
    env.step_count = torch.full((2,), k)
    ctx = env._context()
    live = torch.tensor([k <= ends[0], k <= ends[1]])
    env.metrics.accumulate(ctx, live)
    done = torch.tensor([k == ends[0], k == ends[1]])
    env.metrics.finish(done, env.world_task, torch.zeros(2, dtype=torch.bool))
    for w in np.flatnonzero(done.numpy()):
      expected = tcdm_success(path[1 : ends[w] + 1], targets[1:])
      assert env.metrics.finished()["success"][w].item() == pytest.approx(expected, abs=1e-6)
  # The held frames count: the path alone (its 10 hits of 37 frames) scores less than the tracker.
  assert tcdm_success(path[1:21], targets[1:]) > 10.5 / 37


def test_observation_layout():
  env = make_env(("adroit/airplane-fly1", "adroit/hammer-use1"), 2)
  assert env.obs_dims == {"policy": 199, "critic": 199}
  obs = env.obs["policy"]
  # qpos, qvel, then TCDM's 16 hand points: the first is the wrist point of base.xml.
  np.testing.assert_allclose(obs[:, :36].numpy(), env.physics.qpos.numpy(), atol=1e-6)
  wrist = env.model.body("adroit/wrist_point").id
  np.testing.assert_allclose(obs[:, 72:75].numpy(), env.physics.xipos[:, wrist].numpy(), atol=1e-6)
  vocabulary = [t.name for t in registry.split("adroit43")]
  onehot = obs[:, -43:].numpy()
  assert onehot[0, vocabulary.index("adroit/airplane-fly1")] == 1 and onehot[1, vocabulary.index("adroit/hammer-use1")] == 1


# MuJoCo Warp --------------------------------------------------------------------------------------------------


@pytest.mark.parametrize("name", ["adroit/airplane-fly1", "adroit/hammer-strike"])
def test_warp_matches_mujoco_c_on_adroit_scenes(name):
  """Ten control steps of the bias-compensated Adroit from TCDM's start under controls about its pose, Warp's
  state set to MuJoCo C's before each: float32 against float64, within a few mm through the grasp's contacts."""
  scene = load_task(name)
  mixed = mixed_lib.build_mixed((scene.task.object,), np.zeros(2, dtype=int), family="adroit")
  c = MujocoPhysics(mixed, "cpu", PhysicsCfg(backend="mujoco", nthread=1))
  w = WarpPhysics(mixed, "cpu", PhysicsCfg(backend="warp", nconmax=200, njmax=1000))
  mask = torch.ones(2, dtype=torch.bool)
  state = torch.tensor(scene.qpos_init)[None].repeat(2, 1), torch.tensor(scene.qvel_init)[None].repeat(2, 1)
  c.set_state(mask, *state)
  low, high = scene.model.actuator_ctrlrange.T
  rng = np.random.default_rng(5)
  worst_arm = worst = 0.0
  for _ in range(10):
    w.set_state(mask, c.qpos.clone(), c.qvel.clone())
    ctrl = np.clip(c.qpos[:, :NROBOT].numpy() + 0.1 * rng.uniform(-1, 1, (2, 30)) * (high - low), low, high)
    c.ctrl.copy_(torch.tensor(ctrl))
    w.ctrl.copy_(torch.tensor(ctrl))
    c.step()
    w.step()
    error = np.abs(w.qpos.numpy().astype(np.float64) - c.qpos.numpy())
    worst_arm, worst = max(worst_arm, error[:, :6].max()), max(worst, error.max())
    np.testing.assert_allclose(w.xipos[:, mixed.object_body].numpy(), c.xipos[:, mixed.object_body].numpy(), atol=5e-3)
  assert not w.overflow().overflowed
  assert worst_arm < 1e-4 and worst < 5e-3, (worst_arm, worst)


def test_env_on_warp_with_a_mixed_model_matches_mujoco_c():
  """Two objects in one Warp model (per-world meshes and inertia) against the MuJoCo C backend, first step."""
  tasks = ("adroit/airplane-fly1", "adroit/cup-drink1")
  envs = {b: MyoDexEnv(env_cfg(tasks=tasks, num_envs=2, physics=PhysicsCfg(backend=b, nthread=1))) for b in ("warp", "mujoco")}
  assert envs["warp"].mixed.fields["geom_dataid"].shape[0] == 2
  actions = torch.tensor(np.random.default_rng(6).uniform(-0.2, 0.2, (2, 30)), dtype=torch.float32)
  results = {b: env.step(actions) for b, env in envs.items()}
  np.testing.assert_allclose(results["warp"].ctx.obj_pos.numpy(), results["mujoco"].ctx.obj_pos.numpy(), atol=1e-3)
  np.testing.assert_allclose(results["warp"].reward.numpy(), results["mujoco"].reward.numpy(), rtol=0.05)
