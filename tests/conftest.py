"""Shared fixtures. Physics runs on Warp's CPU device: the first step of a fresh process with an empty Warp
kernel cache compiles MuJoCo Warp's kernels (about a minute on two cores); later runs load them from the cache."""

import os

import pytest

os.environ.setdefault("WARP_CACHE_PATH", os.path.expanduser("~/.cache/warp"))


@pytest.fixture(scope="session", autouse=True)
def _quiet_warp():
  import warp as wp

  wp.config.quiet = True
  wp.init()
