"""The asset cache: MyoSuite 2.12.2's wheel used as a data archive.

MyoSuite's package metadata pins an older MuJoCo, so it is never installed. Its wheel is downloaded with
`pip download --no-deps`, checked against the sha256 in `assets/manifest.json`, and only the members the
scenes need are extracted into the cache directory:

  <cache>/myosuite-2.12.2-py3-none-any.whl    the verified archive
  <cache>/myosuite-2.12.2/                    the extracted members, complete once COMPLETE exists

The cache directory is `--cache-dir` where a command takes it, else `$MYODEX_WARP_CACHE`, else
`~/.cache/myodex-warp`. Fetching is idempotent and safe when several processes fetch at once: an exclusive
file lock serialises them, extraction goes to a temporary directory that is renamed into place, and a
directory without its COMPLETE marker is treated as absent.
"""

from __future__ import annotations

import fcntl
import hashlib
import json
import os
import shutil
import subprocess
import sys
import tempfile
import zipfile
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

from myodex_warp.errors import MyoDexError

CACHE_ENV = "MYODEX_WARP_CACHE"
PROJECT_ROOT = Path(__file__).resolve().parents[2]
MANIFEST_PATH = PROJECT_ROOT / "assets" / "manifest.json"
_COMPLETE = "COMPLETE"


@dataclass(frozen=True)
class Manifest:
  """What to fetch: the archive's name and checksum, and the member prefixes to extract."""

  package: str
  version: str
  filename: str
  sha256: str
  members: tuple[str, ...]


def load_manifest(path: Path = MANIFEST_PATH) -> Manifest:
  raw = json.loads(path.read_text())
  archive = raw["archive"]
  return Manifest(
    package=archive["package"],
    version=archive["version"],
    filename=archive["filename"],
    sha256=archive["sha256"],
    members=tuple(raw["members"]),
  )


def cache_dir(override: str | os.PathLike | None = None) -> Path:
  """The cache directory: `override`, else `$MYODEX_WARP_CACHE`, else `~/.cache/myodex-warp`."""
  if override:
    return Path(override).expanduser().resolve()
  if os.environ.get(CACHE_ENV):
    return Path(os.environ[CACHE_ENV]).expanduser().resolve()
  return Path("~/.cache/myodex-warp").expanduser().resolve()


def sha256_of(path: Path) -> str:
  digest = hashlib.sha256()
  with open(path, "rb") as f:
    for block in iter(lambda: f.read(1 << 20), b""):
      digest.update(block)
  return digest.hexdigest()


@contextmanager
def locked(directory: Path):
  """Holds an exclusive lock on `directory/.lock` so that concurrent fetches take turns."""
  directory.mkdir(parents=True, exist_ok=True)
  with open(directory / ".lock", "w") as lock:
    fcntl.flock(lock, fcntl.LOCK_EX)
    try:
      yield
    finally:
      fcntl.flock(lock, fcntl.LOCK_UN)


def _download(manifest: Manifest, destination: Path) -> None:
  """Downloads the archive with pip into `destination` (a directory)."""
  spec = f"{manifest.package}=={manifest.version}"
  cmd = [sys.executable, "-m", "pip", "download", "--no-deps", "--only-binary=:all:", "-q", "-d", str(destination), spec]
  result = subprocess.run(cmd, capture_output=True, text=True)
  if result.returncode != 0 or not (destination / manifest.filename).exists():
    tail = (result.stderr or result.stdout).strip().splitlines()[-3:]
    raise MyoDexError(
      f"could not download {manifest.filename} (`{' '.join(cmd[2:])}` failed: {' '.join(tail) or 'no output'}). "
      f"Without network, place the file (sha256 {manifest.sha256}) at {destination.parent / manifest.filename} "
      f"and run `myodex assets fetch` again."
    )


def _verified_archive(manifest: Manifest, root: Path) -> Path:
  """Returns the archive in `root`, downloading it first if it is missing; raises on a wrong checksum."""
  archive = root / manifest.filename
  if not archive.exists():
    with tempfile.TemporaryDirectory(dir=root, prefix=".download-") as tmp:
      _download(manifest, Path(tmp))
      os.replace(Path(tmp) / manifest.filename, archive)
  digest = sha256_of(archive)
  if digest != manifest.sha256:
    raise MyoDexError(
      f"{archive} has sha256 {digest}, expected {manifest.sha256}: the file is corrupt or not MyoSuite "
      f"{manifest.version}. Delete it and run `myodex assets fetch` again."
    )
  return archive


def extracted_dir(root: Path, manifest: Manifest) -> Path:
  return root / f"{manifest.package}-{manifest.version}"


def is_complete(root: Path, manifest: Manifest) -> bool:
  marker = extracted_dir(root, manifest) / _COMPLETE
  return marker.exists() and marker.read_text().strip() == manifest.sha256


def fetch(override: str | os.PathLike | None = None, manifest: Manifest | None = None) -> Path:
  """Makes sure the extracted assets exist and returns their directory (the one holding `myosuite/`)."""
  manifest = manifest or load_manifest()
  root = cache_dir(override)
  target = extracted_dir(root, manifest)
  if is_complete(root, manifest):
    return target
  with locked(root):
    # Another process may have finished while this one waited for the lock.
    if is_complete(root, manifest):
      return target
    archive = _verified_archive(manifest, root)
    staging = Path(tempfile.mkdtemp(dir=root, prefix=".extract-"))
    try:
      with zipfile.ZipFile(archive) as zf:
        members = [n for n in zf.namelist() if n.startswith(manifest.members) and not n.endswith("/")]
        missing = [p for p in manifest.members if not any(n.startswith(p) for n in members)]
        if missing:
          raise MyoDexError(f"{archive} lacks the members {missing}: it is not the archive the manifest names.")
        zf.extractall(staging, members)
      (staging / _COMPLETE).write_text(manifest.sha256 + "\n")
      # A half-extracted directory left by a killed process is replaced whole.
      if target.exists():
        shutil.rmtree(target)
      os.replace(staging, target)
    finally:
      shutil.rmtree(staging, ignore_errors=True)
  return target


def verified_archive(override: str | os.PathLike | None = None, manifest: Manifest | None = None) -> Path:
  """The downloaded wheel itself (for the peer check's venv), downloaded if missing, its sha256 checked."""
  manifest = manifest or load_manifest()
  root = cache_dir(override)
  with locked(root):
    return _verified_archive(manifest, root)


def myosuite_dir(override: str | os.PathLike | None = None) -> Path:
  """The extracted `myosuite/` package directory, fetched on first use."""
  return fetch(override) / "myosuite"
