"""`myodex render`: a policy's rollout as a video (.mp4) or an animated GIF, drawn by MuJoCo's own renderer.

Each world is drawn offscreen by `mujoco.Renderer` on its own task's model (`Recorded.models`), with MuJoCo C
recomputing its kinematics from the recorded qpos and muscle activations (muscles coloured by activation, as
MuJoCo's viewer colours them). The target is a translucent green copy of the object at the target pose, added
to the renderer's scene as `mjvGeom`s. A caption on each world shows its task, the step, the object's error and
how many of the episode's steps so far had it within the 1 cm of success. Several worlds are tiled in a grid.

Offscreen OpenGL is chosen by `MUJOCO_GL` when mujoco is first imported: `egl` (the default set here) on a GPU
machine, or through Mesa's EGL on a CPU machine; `osmesa` where only Mesa's software renderer is installed
(Debian's `libosmesa6`).
"""

from __future__ import annotations

import os

# MuJoCo reads MUJOCO_GL once, when it is first imported; without a display only EGL and OSMesa can render.
os.environ.setdefault("MUJOCO_GL", "egl")

import copy  # noqa: E402
import io  # noqa: E402
from dataclasses import dataclass, field  # noqa: E402
from pathlib import Path  # noqa: E402

import mujoco  # noqa: E402
import numpy as np  # noqa: E402
from PIL import Image, ImageDraw, ImageFont  # noqa: E402

from myodex_warp.errors import MyoDexError  # noqa: E402
from myodex_warp.export.geometry import GHOST_COLOR, GHOST_OPACITY, ghost_body_pose, quat_to_mat, visible_geoms  # noqa: E402
from myodex_warp.export.recorded import Recorded, RecordedArgs, record  # noqa: E402
from myodex_warp.files import atomic_write  # noqa: E402
from myodex_warp.mdp.metrics import SUCCESS_RADIUS  # noqa: E402

EXTENSIONS = (".mp4", ".gif")
_BLOCK = 16
"""H.264 encodes whole 16-pixel macroblocks: an mp4's frames are padded (black) to a multiple, not resized."""


@dataclass
class ViewCfg:
  """How each world is drawn."""

  width: int = 480
  """Pixels of one world's picture; the video tiles the worlds."""
  height: int = 360
  columns: int = 0
  """Worlds per row of the mosaic (0: as square a grid as the number of worlds allows)."""
  camera: str = ""
  """A camera of the model (e.g. `center_cam`), or empty for a free camera on the object's starting place."""
  distance: float = 0.9
  """Free camera: metres from the object's starting place."""
  azimuth: float = 120.0
  """Free camera: degrees about the vertical."""
  elevation: float = -20.0
  """Free camera: degrees above (negative: looking down on) the horizontal."""
  effects: bool = False
  """Shadows, reflections and 4x multisampling: cheap on a GPU (EGL), several seconds a frame in software."""
  ghost: bool = True
  """Draw the target as a translucent copy of the object."""
  caption: bool = True
  """Task, step, error and success written on each world."""


@dataclass
class RenderArgs(RecordedArgs):
  """Render a rollout of a task as an .mp4 video or an animated .gif: hand, muscles, object and target ghost."""

  out: str = "clip.mp4"
  """Output file: .mp4 or .gif."""
  gif: bool = False
  """Write an animated GIF (the output's suffix becomes .gif)."""
  fps: float = 0.0
  """Frames a second of the file; 0 plays the drawn control steps in real time (50 for MyoDM's 0.02 s control
  step, 25 for the Adroit's 0.04 s, divided by `stride`)."""
  stride: int = 1
  """Draw every stride-th control step (a smaller GIF: 2 halves it, still in real time at the default fps)."""
  view: ViewCfg = field(default_factory=ViewCfg)


class WorldView:
  """Draws worlds of one task model: a renderer, the target ghost's geoms and a camera."""

  def __init__(self, model: mujoco.MjModel, object_body: int, view: ViewCfg):
    # A copy, since the visual settings below would otherwise change the caller's model.
    self.model = model = copy.copy(model)
    self.view = view
    if not view.effects:
      # Software rasterisers pay for every multisampled pixel; a GPU does not notice.
      model.vis.quality.offsamples = 0
    # The offscreen framebuffer is the model's (640 x 480 in MyoSuite's scene); a larger picture needs a larger one.
    model.vis.global_.offwidth = max(model.vis.global_.offwidth, view.width)
    model.vis.global_.offheight = max(model.vis.global_.offheight, view.height)
    try:
      self.renderer = mujoco.Renderer(model, height=view.height, width=view.width)
    except Exception as e:  # MuJoCo raises plain exceptions from each OpenGL backend.
      raise MyoDexError(
        f"offscreen rendering failed with MUJOCO_GL={os.environ.get('MUJOCO_GL')!r} ({e}); set MUJOCO_GL=egl "
        "(a GPU, or Mesa's EGL) or MUJOCO_GL=osmesa (apt-get install libosmesa6) before mujoco is imported"
      ) from e
    for flag in (mujoco.mjtRndFlag.mjRND_SHADOW, mujoco.mjtRndFlag.mjRND_REFLECTION):
      self.renderer.scene.flags[flag] = view.effects
    self.option = mujoco.MjvOption()
    self.option.flags[mujoco.mjtVisFlag.mjVIS_ACTIVATION] = True
    self.data = mujoco.MjData(model)
    self.object_body = object_body
    self.ghost_geoms = [g for g in visible_geoms(model) if model.geom_bodyid[g] == object_body]

  def camera(self, qpos: np.ndarray) -> mujoco.MjvCamera | str:
    """The model camera named by the view, or a free camera looking at the object where it is in `qpos`."""
    if self.view.camera:
      if mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_CAMERA, self.view.camera) < 0:
        names = [self.model.camera(i).name for i in range(self.model.ncam)]
        raise MyoDexError(f"unknown camera {self.view.camera!r}; accepted: {', '.join(names)}, or none for a free camera")
      return self.view.camera
    self._set_state(qpos, np.zeros(self.model.na))
    camera = mujoco.MjvCamera()
    camera.type = mujoco.mjtCamera.mjCAMERA_FREE
    camera.lookat[:] = self.data.xipos[self.object_body]
    camera.distance, camera.azimuth, camera.elevation = self.view.distance, self.view.azimuth, self.view.elevation
    return camera

  def _set_state(self, qpos: np.ndarray, act: np.ndarray) -> None:
    self.data.qpos[:] = qpos
    self.data.act[:] = act
    mujoco.mj_forward(self.model, self.data)

  def draw(self, camera, qpos: np.ndarray, act: np.ndarray, target: np.ndarray | None) -> np.ndarray:
    """(height, width, 3) uint8 picture of the state `qpos`, `act`, with the ghost at `target` (7,) pos, quat."""
    self._set_state(qpos, act)
    self.renderer.update_scene(self.data, camera, self.option)
    if target is not None and self.view.ghost:
      self._add_ghost(target)
    return self.renderer.render()

  def _add_ghost(self, target: np.ndarray) -> None:
    """Appends the object's visible geoms, placed on the body frame whose inertial frame is at `target`."""
    m, scene = self.model, self.renderer.scene
    origin, rot = ghost_body_pose(m, self.object_body, target[:3], target[3:])
    rgba = np.array((*GHOST_COLOR, GHOST_OPACITY), dtype=np.float32)
    for g in self.ghost_geoms:
      if scene.ngeom >= scene.maxgeom:
        return
      geom = scene.geoms[scene.ngeom]
      pos = origin + rot @ m.geom_pos[g]
      mat = rot @ quat_to_mat(m.geom_quat[g])
      mujoco.mjv_initGeom(geom, int(m.geom_type[g]), m.geom_size[g], pos, mat.flatten(), rgba)
      if m.geom_type[g] == mujoco.mjtGeom.mjGEOM_MESH:
        # mjvGeom numbers meshes 2 * id (2 * id + 1 is the mesh's convex hull).
        geom.dataid = 2 * int(m.geom_dataid[g])
      geom.matid = -1
      geom.category = mujoco.mjtCatBit.mjCAT_DECOR
      scene.ngeom += 1

  def close(self) -> None:
    self.renderer.close()


def captions(tasks: list[str], pos_err: np.ndarray, done: np.ndarray) -> list[list[str]]:
  """Per step and world, the caption lines: task and step of the episode, then the error (mm) and the steps of
  the episode so far with the object within SUCCESS_RADIUS. pos_err, done: (nstep, nworld)."""
  within = pos_err < SUCCESS_RADIUS
  out, hits, steps = [], np.zeros(len(tasks), int), np.zeros(len(tasks), int)
  for i in range(len(pos_err)):
    hits, steps = hits + within[i], steps + 1
    out.append([f"{tasks[w]}  step {steps[w]}\nerror {1000 * pos_err[i, w]:5.1f} mm  within 1 cm {hits[w]}/{steps[w]}" for w in range(len(tasks))])
    # A finished episode's worlds start the next one at the following step.
    hits, steps = np.where(done[i], 0, hits), np.where(done[i], 0, steps)
  return out


def _write_caption(picture: np.ndarray, text: str) -> np.ndarray:
  image = Image.fromarray(picture)
  draw = ImageDraw.Draw(image, "RGBA")
  font = ImageFont.load_default(size=max(8, picture.shape[0] // 24))
  box = draw.multiline_textbbox((4, 4), text, font=font)
  draw.rectangle((0, 0, box[2] + 4, box[3] + 4), fill=(0, 0, 0, 150))
  draw.multiline_text((4, 4), text, font=font, fill=(255, 255, 255, 255))
  return np.asarray(image)


def mosaic(pictures: list[np.ndarray], columns: int) -> np.ndarray:
  """The pictures (height, width, 3) tiled row by row, `columns` to a row."""
  h, w, _ = pictures[0].shape
  rows = -(-len(pictures) // columns)
  out = np.zeros((rows * h, columns * w, 3), dtype=np.uint8)
  for k, p in enumerate(pictures):
    r, c = divmod(k, columns)
    out[r * h : (r + 1) * h, c * w : (c + 1) * w] = p
  return out


def render_frames(recorded: Recorded, view: ViewCfg, stride: int = 1) -> np.ndarray:
  """(nframe, H, W, 3) uint8: every stride-th recorded step, each world drawn with its task's model."""
  arrays, nworld = recorded.arrays, recorded.env.num_envs
  columns = view.columns or int(np.ceil(np.sqrt(nworld)))
  lines = captions(recorded.tasks, arrays["pos_err"], arrays["done"]) if view.caption else None
  views: dict[int, WorldView] = {}
  world_views = []
  for model in recorded.models:
    if id(model) not in views:
      views[id(model)] = WorldView(model, recorded.env.object_body, view)
    world_views.append(views[id(model)])
  try:
    cameras = [v.camera(arrays["qpos"][0, w]) for w, v in enumerate(world_views)]
    frames = []
    for i in range(0, len(arrays["qpos"]), stride):
      pictures = []
      for w, v in enumerate(world_views):
        picture = v.draw(cameras[w], arrays["qpos"][i, w], arrays["act"][i, w], arrays["target"][i, w])
        pictures.append(_write_caption(picture, lines[i][w]) if lines else picture)
      frames.append(mosaic(pictures, columns))
  finally:
    for v in views.values():
      v.close()
  return np.stack(frames)


def encode(frames: np.ndarray, suffix: str, fps: float) -> bytes:
  """The frames as an H.264 .mp4 (imageio-ffmpeg's bundled ffmpeg) or a looping animated .gif (Pillow)."""
  if suffix == ".gif":
    images = [Image.fromarray(f) for f in frames]
    buffer = io.BytesIO()
    # GIF delays are whole hundredths of a second.
    images[0].save(buffer, format="GIF", save_all=True, append_images=images[1:], duration=10 * round(100 / fps), loop=0)
    return buffer.getvalue()
  import imageio.v3 as iio

  _, h, w, _ = frames.shape
  frames = np.pad(frames, ((0, 0), (0, -h % _BLOCK), (0, -w % _BLOCK), (0, 0)))
  return iio.imwrite("<bytes>", frames, extension=suffix, plugin="FFMPEG", fps=fps, codec="libx264", quality=8, macro_block_size=_BLOCK)


def main(args: RenderArgs) -> dict:
  out = Path(args.out).with_suffix(".gif") if args.gif else Path(args.out)
  if out.suffix not in EXTENSIONS:
    raise MyoDexError(f"--out {args.out!r} must end in one of {', '.join(EXTENSIONS)} (or pass --gif)")
  if args.stride < 1 or args.fps < 0:
    raise MyoDexError(f"--stride must be at least 1 and --fps positive (0: real time), got {args.stride} and {args.fps}")
  if min(args.view.width, args.view.height) < 16:
    raise MyoDexError(f"--view.width and --view.height must be at least 16 pixels, got {args.view.width}x{args.view.height}")
  recorded = record(args)
  frames = render_frames(recorded, args.view, args.stride)
  out.parent.mkdir(parents=True, exist_ok=True)
  data = encode(frames, out.suffix, args.fps or recorded.fps / args.stride)
  atomic_write(out, lambda f: f.write(data))
  success = float(np.mean(recorded.arrays["pos_err"] < SUCCESS_RADIUS))
  print(f"wrote {out}: {len(frames)} frames of {frames.shape[2]}x{frames.shape[1]}, {recorded.env.num_envs} worlds, steps within 1 cm {success:.2f}")
  return {"out": str(out), "frames": len(frames), "width": int(frames.shape[2]), "height": int(frames.shape[1])}
