"""Shared fixtures. Physics runs on Warp's CPU device: the first step of a fresh process with an empty Warp
kernel cache compiles MuJoCo Warp's kernels (about a minute on two cores); later runs load them from the cache.

`runs` and `prior` (a tiny multi-task run on `tiny_runs.TASKS`, 2 iterations) are trained once per session for
every test module that needs a checkpoint."""

import os

# MuJoCo picks its OpenGL backend when first imported: the rendering tests draw with Mesa's OSMesa (Debian's
# libosmesa6, which .ci/run installs), which needs neither a display nor a GPU.
os.environ.setdefault("MUJOCO_GL", "osmesa")

import pytest  # noqa: E402
from tiny_runs import script, tiny_args  # noqa: E402

os.environ.setdefault("WARP_CACHE_PATH", os.path.expanduser("~/.cache/warp"))


@pytest.fixture(scope="session", autouse=True)
def _quiet_warp():
  import warp as wp

  wp.config.quiet = True
  wp.init()


@pytest.fixture(scope="session")
def runs(tmp_path_factory):
  return tmp_path_factory.mktemp("runs")


@pytest.fixture(scope="session")
def prior(runs):
  return script("multitask").main(tiny_args(runs, "prior"))
