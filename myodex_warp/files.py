"""Atomic file writes: a file is either its previous complete content or its new one, never a partial write."""

from __future__ import annotations

import os
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import IO


def atomic_write(path: str | Path, write: Callable[[IO[bytes]], None]) -> Path:
  """Calls `write` on a temporary file beside `path`, forces it to disk and renames it over `path`.

  The temporary name is unique, so processes writing the same path at once never share one; it is removed if
  `write` fails or the process is interrupted. The directory is synced too, for the rename to be durable.
  The file gets the mode a plain `open` would give it (an existing file's own, else 0o666 less the umask), since
  `mkstemp` creates it readable by its owner alone and run directories are often shared by a group.
  """
  path = Path(path)
  fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
  try:
    os.fchmod(fd, _mode_for(path))
    with os.fdopen(fd, "wb") as f:
      write(f)
      f.flush()
      os.fsync(f.fileno())
    os.replace(tmp, path)
  finally:
    Path(tmp).unlink(missing_ok=True)
  directory = os.open(path.parent, os.O_RDONLY)
  try:
    os.fsync(directory)
  finally:
    os.close(directory)
  return path


def _mode_for(path: Path) -> int:
  """The permission bits `open(path, "w")` would leave: the existing file's, else 0o666 less the umask."""
  try:
    return path.stat().st_mode & 0o7777
  except FileNotFoundError:
    # The umask can only be read by setting it; it is put back at once.
    umask = os.umask(0)
    os.umask(umask)
    return 0o666 & ~umask


def atomic_write_text(path: str | Path, text: str) -> Path:
  return atomic_write(path, lambda f: f.write(text.encode()))
