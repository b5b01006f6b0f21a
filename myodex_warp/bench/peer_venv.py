"""The peer check's own virtual environment: MuJoCo 3.6 and MyoSuite 2.12.2, apart from the project's MuJoCo.

MyoSuite's metadata pins mujoco<3.7 and the project pins mujoco==4.0.0, so MyoSuite never joins the project's
dependencies. The peer check builds, once, a venv of its own in the asset cache,

  <cache>/peer-venv-<hash>/        complete once its COMPLETE marker exists

with every package pinned and installed with `--no-deps` (the set MyoSuite's `TrackEnv` import needs, found by
importing it in an empty venv) and MyoSuite from the already verified wheel. `<hash>` covers the Python
version, the pins and the wheel's sha256, so a change of any makes a new venv. The build runs under the cache's
lock; a directory without its marker (an interrupted build) is removed and built again. Work is handed to
`peer_worker.py` (a file of this package run by the venv's Python) through .json and .npz files.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import subprocess
import sys
import tempfile
import venv
from pathlib import Path

import numpy as np

from myodex_warp.errors import MyoDexError
from myodex_warp.sim import assets

PEER_MUJOCO = "3.6.0"
PEER_PACKAGES = (
  f"mujoco=={PEER_MUJOCO}",
  # mujoco's own dependencies.
  "absl-py==2.5.1",
  "etils==1.15.0",
  "glfw==2.11.1",
  "numpy==2.4.6",
  "PyOpenGL==4.0.0",
  # What `import myosuite.envs.myo.myodm` and gym.make of a TrackEnv import (MyoSuite asks gymnasium<1.3).
  "gymnasium==1.2.3",
  "cloudpickle==3.1.3",
  "Farama-Notifications==0.0.6",
  "typing_extensions==4.16.0",
  "packaging==26.4",
  "flatten-dict==0.6.0",
  "imageio==2.38.2",
  "pillow==13.0.0",
  "GitPython==3.2.1",
  "gitdb==4.0.12",
  "smmap==5.0.3",
  "termcolor==3.4.0",
)
WORKER = Path(__file__).with_name("peer_worker.py")
_COMPLETE = "COMPLETE"


def venv_dir(cache: str | os.PathLike | None = None) -> Path:
  manifest = assets.load_manifest()
  key = json.dumps([sys.version_info[:2], PEER_PACKAGES, manifest.sha256]).encode()
  return assets.cache_dir(cache) / f"peer-venv-{hashlib.sha256(key).hexdigest()[:12]}"


def _python(directory: Path) -> Path:
  return directory / "bin" / "python"


def _run(cmd: list[str], what: str) -> str:
  result = subprocess.run(cmd, capture_output=True, text=True)
  if result.returncode != 0:
    tail = "\n".join((result.stderr or result.stdout).strip().splitlines()[-8:])
    raise MyoDexError(f"{what} failed (`{' '.join(map(str, cmd))}`):\n{tail}")
  return result.stdout


def ensure_venv(cache: str | os.PathLike | None = None, log=print) -> Path:
  """The peer venv's Python, building the venv first if it is missing or incomplete."""
  directory = venv_dir(cache)
  if (directory / _COMPLETE).exists():
    return _python(directory)
  wheel = assets.verified_archive(cache)
  with assets.locked(directory.parent):
    if (directory / _COMPLETE).exists():
      return _python(directory)
    if directory.exists():
      shutil.rmtree(directory)
    log(f"building the peer venv {directory} (MuJoCo {PEER_MUJOCO}, MyoSuite from {wheel.name})")
    # Without a pip of its own (ensurepip takes as long as the rest): this process's pip installs into it.
    venv.EnvBuilder(with_pip=False, clear=True).create(directory)
    python = str(_python(directory))
    pip = [sys.executable, "-m", "pip", "--python", python, "install", "-q", "--no-deps", "--disable-pip-version-check"]
    _run([*pip, *PEER_PACKAGES, str(wheel)], "installing the peer venv's packages")
    _run([python, "-c", "import mujoco, myosuite.envs.myo.myodm"], "importing MyoSuite in the peer venv")
    (directory / _COMPLETE).write_text("\n".join(PEER_PACKAGES) + "\n")
  return _python(directory)


def run_worker(python: Path, mode: str, jobs: list[dict], inputs: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
  """Runs `peer_worker.py` in the venv on `jobs` and returns its outputs (see the worker's docstring)."""
  with tempfile.TemporaryDirectory(prefix="myodex-peer-") as tmp:
    request = Path(tmp) / "request.json"
    np.savez(Path(tmp) / "in.npz", **inputs)
    request.write_text(json.dumps({"mode": mode, "jobs": jobs, "inputs": f"{tmp}/in.npz", "outputs": f"{tmp}/out.npz"}))
    # One thread: the worker steps one episode at a time, and CI has two cores.
    env = {**os.environ, "OMP_NUM_THREADS": "1", "PYTHONNOUSERSITE": "1"}
    env.pop("PYTHONPATH", None)
    result = subprocess.run([str(python), str(WORKER), str(request)], capture_output=True, text=True, env=env)
    if result.returncode != 0:
      tail = "\n".join(result.stderr.strip().splitlines()[-12:])
      raise MyoDexError(f"the peer worker ({mode}) failed with exit code {result.returncode}:\n{tail}")
    with np.load(Path(tmp) / "out.npz") as out:
      return {k: out[k] for k in out.files}
