"""USD export: a stage re-opened with pxr matches the MjData it was recorded from."""

from __future__ import annotations

import dataclasses

import mujoco
import numpy as np
import pytest
from pxr import Usd, UsdGeom

from myodex_warp.errors import MyoDexError
from myodex_warp.export.usd import ACT_COLOR_HIGH, ACT_COLOR_LOW, UsdRollout, export_usd, tendon_strands
from myodex_warp.sim.scene import load_task

TASKS = ("cup-drink1", "airplane-fly1")
NFRAME = 50
SUBSTEPS = 10
SPACING = 1.5
METADATA = {"tasks": list(TASKS), "policy": "random", "success": 0.25, "seed": 7, "solved": False}


@dataclasses.dataclass
class Recording:
  rollout: UsdRollout
  geom_xpos: list[np.ndarray]
  """Per world, (nframe, ngeom, 3)."""
  geom_xmat: list[np.ndarray]
  """Per world, (nframe, ngeom, 9)."""
  wrap_points: list[list[list[np.ndarray]]]
  """Per world, frame and tendon, the tendon's wrap points (ten_wrapnum, 3)."""


def _record(models: list[mujoco.MjModel], qpos0: list[np.ndarray], object_body: list[int], seed: int) -> Recording:
  """Steps each world from qpos0 with random controls in [0, 1], recording one frame per SUBSTEPS steps."""
  rng = np.random.default_rng(seed)
  nworld = len(models)
  qpos = np.zeros((NFRAME, nworld, models[0].nq))
  act = np.zeros((NFRAME, nworld, models[0].na))
  target_pos = np.zeros((NFRAME, nworld, 3))
  target_quat = np.zeros((NFRAME, nworld, 4))
  geom_xpos, geom_xmat, wrap_points = [], [], []
  for k, model in enumerate(models):
    data = mujoco.MjData(model)
    data.qpos[:] = qpos0[k]
    xpos, xmat, points = [], [], []
    for i in range(NFRAME):
      data.ctrl[:] = rng.uniform(0.0, 1.0, model.nu)
      for _ in range(SUBSTEPS):
        mujoco.mj_step(model, data)
      mujoco.mj_forward(model, data)
      qpos[i, k] = data.qpos
      act[i, k] = data.act
      # The target is the object's own inertial pose, so the ghost must coincide with the object.
      target_pos[i, k] = data.xipos[object_body[k]]
      mujoco.mju_mat2Quat(target_quat[i, k], data.ximat[object_body[k]])
      xpos.append(data.geom_xpos.copy())
      xmat.append(data.geom_xmat.copy())
      flat = data.wrap_xpos.reshape(-1, 3)
      points.append([flat[a : a + n].copy() for a, n in zip(data.ten_wrapadr, data.ten_wrapnum)])
    geom_xpos.append(np.array(xpos))
    geom_xmat.append(np.array(xmat))
    wrap_points.append(points)
  rollout = UsdRollout(
    models=models,
    qpos=qpos,
    act=act,
    target_pos=target_pos,
    target_quat=target_quat,
    object_body=object_body,
    metadata=METADATA,
    world_spacing=SPACING,
  )
  return Recording(rollout, geom_xpos, geom_xmat, wrap_points)


@pytest.fixture(scope="module")
def recording() -> Recording:
  scenes = [load_task(name) for name in TASKS]
  return _record([s.model for s in scenes], [s.qpos_init for s in scenes], [s.object_body for s in scenes], 0)


@pytest.fixture(scope="module", params=[".usda", ".usdc"])
def exported(request, recording, tmp_path_factory):
  path = tmp_path_factory.mktemp("usd") / f"rollout{request.param}"
  info = export_usd(recording.rollout, path)
  return path, info


@pytest.fixture(scope="module")
def stage(exported) -> Usd.Stage:
  return Usd.Stage.Open(str(exported[0]))


def _transform(stage: Usd.Stage, path: str, time: int) -> np.ndarray:
  return np.array(stage.GetPrimAtPath(path).GetAttribute("xformOp:transform").Get(time))


def test_stage_timing_and_units(stage, exported):
  assert stage.GetStartTimeCode() == 0
  assert stage.GetEndTimeCode() == NFRAME - 1
  assert stage.GetTimeCodesPerSecond() == 50.0
  assert UsdGeom.GetStageUpAxis(stage) == UsdGeom.Tokens.z
  assert UsdGeom.GetStageMetersPerUnit(stage) == 1.0
  assert exported[1]["frames"] == NFRAME and exported[1]["worlds"] == len(TASKS)


@pytest.mark.parametrize("time", [0, 17, NFRAME - 1])
def test_geom_transforms_match_mujoco(stage, recording, time):
  for k, model in enumerate(recording.rollout.models):
    obj = model.body(TASKS[k].split("-")[0]).id
    for g, path in [(model.geom("humerus").id, "hand/humerus"), (model.geom("2distph").id, "hand/_2distph")]:
      prim = stage.GetPrimAtPath(f"/World/env_{k}/{path}")
      local = np.array(UsdGeom.Xformable(prim).GetLocalTransformation(time))
      np.testing.assert_allclose(local[3, :3], recording.geom_xpos[k][time, g], atol=1e-5)
      np.testing.assert_allclose(local[:3, :3].T, recording.geom_xmat[k][time, g].reshape(3, 3), atol=1e-5)
      world = np.array(UsdGeom.Xformable(prim).ComputeLocalToWorldTransform(time))
      np.testing.assert_allclose(world[3, :3], recording.geom_xpos[k][time, g] + [k * SPACING, 0, 0], atol=1e-5)
    visual = model.geom(f"{model.body(obj).name}_visual").id
    matrix = _transform(stage, f"/World/env_{k}/object/{model.geom(visual).name}", time)
    np.testing.assert_allclose(matrix[3, :3], recording.geom_xpos[k][time, visual], atol=1e-5)
    np.testing.assert_allclose(matrix[:3, :3].T, recording.geom_xmat[k][time, visual].reshape(3, 3), atol=1e-5)


def test_ghost_sits_on_object_when_target_is_its_pose(stage, recording):
  for k, model in enumerate(recording.rollout.models):
    name = f"{TASKS[k].split('-')[0]}_visual"
    for time in (0, NFRAME - 1):
      ghost = UsdGeom.Xformable(stage.GetPrimAtPath(f"/World/env_{k}/target/{name}"))
      real = UsdGeom.Xformable(stage.GetPrimAtPath(f"/World/env_{k}/object/{name}"))
      np.testing.assert_allclose(
        np.array(ghost.ComputeLocalToWorldTransform(time)), np.array(real.ComputeLocalToWorldTransform(time)), atol=1e-5
      )
    opacity = UsdGeom.Gprim(stage.GetPrimAtPath(f"/World/env_{k}/target/{name}")).GetDisplayOpacityPrimvar().Get()
    assert opacity[0] == pytest.approx(0.3)


def test_muscle_curves_follow_wrap_points_and_activation(stage, recording):
  for k, model in enumerate(recording.rollout.models):
    t = model.tendon("FDS2_tendon").id
    curve = UsdGeom.BasisCurves(stage.GetPrimAtPath(f"/World/env_{k}/muscles/FDS2_tendon"))
    for time in (3, 31):
      points = np.array(curve.GetPointsAttr().Get(time))
      np.testing.assert_allclose(points, recording.wrap_points[k][time][t], atol=1e-5)
      assert list(curve.GetCurveVertexCountsAttr().Get(time)) == [len(points)]
    tendon_actuators = model.actuator_trntype == mujoco.mjtTrn.mjTRN_TENDON
    a = int(np.flatnonzero(tendon_actuators & (model.actuator_trnid[:, 0] == t))[0])
    level = recording.rollout.act[:, k, model.actuator_actadr[a]]
    lo, hi = int(np.argmin(level)), int(np.argmax(level))
    assert level[hi] - level[lo] > 0.1
    colors = {i: np.array(curve.GetDisplayColorPrimvar().Get(i))[0] for i in (lo, hi)}
    assert not np.allclose(colors[lo], colors[hi])
    for i, color in colors.items():
      expected = np.array(ACT_COLOR_LOW) + level[i] * (np.array(ACT_COLOR_HIGH) - np.array(ACT_COLOR_LOW))
      np.testing.assert_allclose(color, expected, atol=1e-6)


def test_prim_names_are_stable(stage):
  for path in ("/World/env_0/hand/humerus", "/World/env_0/hand/geom_0", "/World/env_1/object/airplane_visual",
               "/World/env_0/muscles/ECRL_tendon", "/World/env_1/target"):
    assert stage.GetPrimAtPath(path).IsValid(), path
  names = [p.GetName() for p in stage.GetPrimAtPath("/World/env_0/muscles").GetChildren()]
  assert len(names) == 39 and names[0] == "ECRL_tendon"
  # The collision pieces (group 3) and the hidden skin are not exported.
  assert not stage.GetPrimAtPath("/World/env_0/object/cup_contact0").IsValid()
  assert not stage.GetPrimAtPath("/World/env_0/hand/body").IsValid()


def test_metadata_round_trips(stage):
  data = stage.GetRootLayer().customLayerData
  assert list(data["tasks"]) == list(TASKS)
  assert data["policy"] == "random" and data["success"] == 0.25 and data["seed"] == 7 and data["solved"] is False


def test_rejects_bad_input(recording, tmp_path):
  with pytest.raises(MyoDexError, match=r"\.usdz"):
    export_usd(recording.rollout, tmp_path / "rollout.usdz")
  bad = dataclasses.replace(recording.rollout, act=recording.rollout.act[:, :, :5])
  with pytest.raises(MyoDexError, match="act has shape"):
    export_usd(bad, tmp_path / "rollout.usda")
  bad = dataclasses.replace(recording.rollout, target_quat=None)
  with pytest.raises(MyoDexError, match="together"):
    export_usd(bad, tmp_path / "rollout.usda")


PRIMITIVES_XML = """
<mujoco>
  <worldbody>
    <geom name="floor" type="plane" size="0 0 1"/>
    <site name="s0" pos="0.1 0 1"/>
    <site name="s1" pos="-0.1 0 1"/>
    <body name="block" pos="0 0 0.5">
      <joint name="lift" type="slide" axis="0 0 1"/>
      <geom name="box" type="box" size="0.1 0.05 0.02" rgba="1 0 0 1"/>
      <geom name="ball" type="sphere" size="0.03" pos="0 0 0.1"/>
      <geom name="pill" type="capsule" size="0.02 0.05" pos="0.1 0 0"/>
      <geom name="can" type="cylinder" size="0.02 0.05" pos="-0.1 0 0"/>
      <geom name="egg" type="ellipsoid" size="0.03 0.02 0.01" pos="0 0.1 0"/>
      <geom name="hidden" type="sphere" size="0.03" group="3"/>
      <geom name="clear" type="sphere" size="0.03" rgba="1 1 1 0"/>
      <site name="b0" pos="0.05 0 0.02"/>
      <site name="b1" pos="-0.05 0 0.02"/>
    </body>
  </worldbody>
  <tendon>
    <spatial name="rope">
      <site site="s0"/><site site="b0"/>
      <pulley divisor="2"/>
      <site site="s1"/><site site="b1"/>
    </spatial>
  </tendon>
  <actuator><general tendon="rope" dyntype="filter" dynprm="0.05"/></actuator>
</mujoco>
"""


def test_primitives_and_pulley(tmp_path):
  model = mujoco.MjModel.from_xml_string(PRIMITIVES_XML)
  recording = _record([model], [model.qpos0], [model.body("block").id], 1)
  export_usd(recording.rollout, tmp_path / "primitives.usd")
  stage = Usd.Stage.Open(str(tmp_path / "primitives.usd"))
  types = {p.GetName(): p.GetTypeName() for p in stage.GetPrimAtPath("/World/env_0/object").GetChildren()}
  assert types == {"box": "Cube", "ball": "Sphere", "pill": "Capsule", "can": "Cylinder", "egg": "Sphere"}
  assert stage.GetPrimAtPath("/World/env_0/hand/floor").GetTypeName() == "Mesh"
  box = UsdGeom.Xformable(stage.GetPrimAtPath("/World/env_0/object/box"))
  # The unit cube scaled by the half-sizes spans the box; the translation is still geom_xpos.
  local = np.array(box.GetLocalTransformation(NFRAME - 1))
  np.testing.assert_allclose(np.abs(local[:3, :3]).sum(axis=1), [0.1, 0.05, 0.02], atol=1e-6)
  np.testing.assert_allclose(local[3, :3], recording.geom_xpos[0][NFRAME - 1, model.geom("box").id], atol=1e-6)
  # The pulley splits the rope into two strands; its placeholder point is not drawn.
  curve = UsdGeom.BasisCurves(stage.GetPrimAtPath("/World/env_0/muscles/rope"))
  wrap = recording.wrap_points[0][NFRAME - 1][0]
  assert list(curve.GetCurveVertexCountsAttr().Get(NFRAME - 1)) == [2, 2]
  np.testing.assert_allclose(np.array(curve.GetPointsAttr().Get(NFRAME - 1)), wrap[[0, 1, 3, 4]], atol=1e-6)


def test_tendon_strands_drops_short_branches():
  points = np.arange(18, dtype=np.float32).reshape(6, 3)
  pulley = np.array([False, True, False, False, True, False])
  kept, counts = tendon_strands(points, pulley)
  assert counts == [2]
  np.testing.assert_array_equal(kept, points[[2, 3]])
