"""Trains (or evaluates) a single-task expert on the MyoHand with the lighter arm mount of `scripts/arm_mount_lag.py`.

A diagnostic, not an option of the environment: the hidden skin mesh of the body (77 kg of the mount's 82) is
massless and the mount's subtree gravity-compensated, so that a run shows whether the mount's weight is what keeps
a policy from following the reference. It runs `train/single_task.py` on the MuJoCo C backend with every MyoDM
scene compiled that way; every flag is that script's. The run's config does not record the mount, so keep such
runs apart from the project's (`--runner.log-root runs/light_mount`), and evaluate them through this script too
(`eval` and then `myodex eval`'s flags), so that the evaluation steps the same mount.

    python scripts/light_mount_train.py --device cpu --env.tasks airplane-pass1 --runner.log-root runs/light_mount
    python scripts/light_mount_train.py eval --checkpoint runs/light_mount/<run>/latest.pt --episodes 64
"""

from __future__ import annotations

import functools
import sys
from collections.abc import Callable
from pathlib import Path

import mujoco

from myodex_warp import cli
from myodex_warp.errors import MyoDexError
from myodex_warp.sim import scene
from myodex_warp.sim.mount import MountCfg
from myodex_warp.training.config import run_script

sys.path[:0] = [str(Path(__file__).parent), str(Path(__file__).parents[1] / "train")]
from arm_mount_lag import compile_light_mount  # noqa: E402
import single_task  # noqa: E402


@functools.cache
def _light_scene(obj: str, cache: str | None, mount: MountCfg) -> mujoco.MjModel:
  if not mount.is_myosuite:
    raise MyoDexError(f"light_mount_train.py makes its own mount; leave --env.mount at its defaults, not {mount}")
  model = compile_light_mount(obj, cache)
  scene._hide_skin(model)
  return model


def train_or_eval_on_mujoco_c(script: str, argv: list[str] | None, patch: Callable[[], None]):
  """Runs `train/single_task.py` with `argv`, or `myodex eval` with the flags after `eval`, once `patch()` has
  changed the MuJoCo C backend's model or step; refuses MuJoCo Warp, which the patches do not reach."""
  argv = sys.argv[1:] if argv is None else argv
  if any(a.startswith("cuda") or a == "warp" for a in argv):
    raise MyoDexError(f"{script} runs on the MuJoCo C backend only; use --device cpu")
  patch()
  if argv[:1] == ["eval"]:
    raise SystemExit(cli.main(argv))
  return single_task.main(argv)


def _use_light_scenes() -> None:
  # compile_scene looks the compiled scene up through this module attribute, so every scene loaded from here on
  # (the environment's, the buffer counts') has the light mount. MuJoCo Warp builds its mixed model from the
  # family's specs, which this does not change.
  scene._compile = _light_scene


def main(argv: list[str] | None = None):
  return train_or_eval_on_mujoco_c("light_mount_train.py", argv, _use_light_scenes)


if __name__ == "__main__":
  run_script(main)
