"""Figures written to disk, for every layer that draws one (training curves, analysis plots)."""

from __future__ import annotations

from pathlib import Path

from matplotlib.figure import Figure


def save_figure(fig: Figure, path: str | Path) -> Path:
  """Saves `fig` as a PNG at `path`, creating its folder."""
  path = Path(path)
  path.parent.mkdir(parents=True, exist_ok=True)
  fig.savefig(path, dpi=120)
  return path
