"""Videos: MuJoCo's offscreen renderer draws the hand, the object where qpos puts it and the target ghost; the
captions count the steps within 1 cm per episode; `myodex render` writes a GIF of a checkpoint's rollout, and
an mp4 that reads back.

Rendering runs on the CPU (OSMesa, tests/conftest.py) at a small resolution: about 3 s to set up a renderer
for a task model, a fraction of a second a frame.
"""

import imageio.v3 as iio
import mujoco
import numpy as np
import pytest
from PIL import Image

from myodex_warp import cli
from myodex_warp.errors import MyoDexError
from myodex_warp.export.video import ViewCfg, WorldView, captions, encode
from myodex_warp.mdp.context import OBJECT_SLIDES
from myodex_warp.sim.scene import load_task

VIEW = ViewCfg(width=96, height=72, caption=False)


@pytest.fixture(scope="module")
def cup():
  scene = load_task("cup-drink1")
  view = WorldView(scene.model, scene.object_body, VIEW)
  yield scene, view
  view.close()


def _object_pose(scene, qpos: np.ndarray) -> np.ndarray:
  """(7,) the object's inertial-frame position and quaternion in the state qpos, from MuJoCo C."""
  data = mujoco.MjData(scene.model)
  data.qpos[:] = qpos
  mujoco.mj_kinematics(scene.model, data)
  quat = np.zeros(4)
  mujoco.mju_mat2Quat(quat, data.ximat[scene.object_body])
  return np.concatenate((data.xipos[scene.object_body], quat))


def test_frames_show_the_object_where_qpos_puts_it_and_the_ghost_at_the_target(cup):
  scene, view = cup
  act = np.zeros(scene.model.na)
  qpos = scene.qpos_init.copy()
  camera = view.camera(qpos)
  start = view.draw(camera, qpos, act, None).astype(int)
  assert start.shape == (72, 96, 3)
  # Not blank: the table, hand and cup give many distinct colours.
  assert start.std() > 20 and len(np.unique(start.reshape(-1, 3), axis=0)) > 200
  np.testing.assert_array_equal(view.draw(camera, qpos, act, None), start)
  moved = qpos.copy()
  moved[OBJECT_SLIDES.start] += 0.08
  changed = np.abs(view.draw(camera, moved, act, None).astype(int) - start).sum(-1) > 30
  # The cup leaves its place and appears at the new one; the hand and table stay where they were.
  assert 60 < changed.sum() < 0.3 * changed.size
  # The ghost at the moved pose is drawn in translucent green where the cup would be.
  ghosted = view.draw(camera, qpos, act, _object_pose(scene, moved)).astype(int)
  ghost = np.abs(ghosted - start).sum(-1) > 30
  assert 30 < ghost.sum() < 0.3 * ghost.size
  gain = (ghosted - start)[ghost].mean(0)
  assert gain[1] > gain[0] and gain[1] > gain[2]
  assert (ghost & changed).sum() > 0.3 * ghost.sum()


def test_captions_count_steps_within_one_centimetre_per_episode():
  pos_err = np.array([[0.005, 0.02], [0.008, 0.009], [0.02, 0.001]])
  done = np.array([[False, False], [True, False], [False, False]])
  lines = captions(["cup-drink1", "airplane-fly1"], pos_err, done)
  assert lines[0] == ["cup-drink1  step 1\nerror   5.0 mm  within 1 cm 1/1", "airplane-fly1  step 1\nerror  20.0 mm  within 1 cm 0/1"]
  assert [line.split("within 1 cm ")[1] for line in lines[1]] == ["2/2", "1/2"]
  # World 0's episode ended at the second step: the third is step 1 of the next.
  assert lines[2][0] == "cup-drink1  step 1\nerror  20.0 mm  within 1 cm 0/1"
  assert lines[2][1].endswith("within 1 cm 2/3")


def test_render_command_writes_a_gif_of_a_checkpoint_and_mp4_encodes(prior, tmp_path):
  out = tmp_path / "clip.mp4"
  args = ["render", "--task", "cup-drink1,airplane-fly1", "--checkpoint", str(prior.checkpoint), "--worlds", "2", "--steps", "3"]
  assert cli.main([*args, "--view.width", "48", "--view.height", "40", "--gif", "--out", str(out)]) == 0
  gif = Image.open(tmp_path / "clip.gif")
  # Two worlds side by side, in real time by default: a frame a 0.02 s control step.
  assert gif.n_frames == 3 and gif.size == (96, 40) and gif.info["duration"] == 20
  frames = np.stack([np.asarray(gif.convert("RGB"))] * 2)
  frames[1] = 255 - frames[1]
  (tmp_path / "two.mp4").write_bytes(encode(frames, ".mp4", fps=50.0))
  # H.264 takes whole 16-pixel blocks: the 40 rows are padded to 48.
  back = iio.imread(tmp_path / "two.mp4", plugin="FFMPEG")
  assert back.shape == (2, 48, 96, 3)
  assert np.abs(back[:, :40].astype(int) - frames).mean() < 12 and back[:, 40:].max() < 40
  assert cli.main([*args, "--out", str(tmp_path / "clip.avi")]) == 2
  with pytest.raises(MyoDexError, match="unknown camera 'nope'"):
    WorldView(load_task("cup-drink1").model, 0, ViewCfg(width=16, height=16, camera="nope")).camera(None)
