"""Robustness to noise in the observed object position: success against noise level (the paper's Fig. A.6).

A sweep is a set of eval documents (format in `myodex_warp.analysis.report`) of one policy that differ in
`noise_mm`. Documents of a label at the same noise level are pooled, so a policy evaluated one task per file
forms one point per level. Every level of a label must hold the same tasks, so that the points compare like
with like.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
from matplotlib.figure import Figure

from myodex_warp.analysis.report import Evaluation, load_eval, merge_tasks
from myodex_warp.errors import MyoDexError
from myodex_warp.figures import save_figure


def noise_curve(label: str, docs: list[dict]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
  """Success of the eval documents `docs` of `label` per noise level.

  Returns noise levels in mm (nlevel,), ascending, and the mean and std of task success over the tasks (nlevel,).
  """
  if not docs:
    raise MyoDexError(f"noise sweep {label!r} has no evaluations")
  by_level: dict[float, list[Evaluation]] = {}
  for doc in docs:
    by_level.setdefault(float(doc["noise_mm"]), []).append(Evaluation(Path(doc["checkpoint"]), doc))
  levels = sorted(by_level)
  tasks = [merge_tasks(by_level[level], f"noise sweep {label!r} at {level:g} mm") for level in levels]
  for level, level_tasks in zip(levels[1:], tasks[1:]):
    if set(level_tasks) != set(tasks[0]):
      raise MyoDexError(
        f"noise sweep {label!r} evaluates tasks {sorted(level_tasks)} at {level:g} mm but {sorted(tasks[0])} "
        f"at {levels[0]:g} mm; evaluate the same tasks at every noise level"
      )
  success = [np.array([entry["success"] for entry in level_tasks.values()]) for level_tasks in tasks]
  return np.array(levels), np.array([s.mean() for s in success]), np.array([s.std() for s in success])


def plot_noise_sweep(sweeps: dict[str, list[dict]], path: str | Path) -> Path:
  """Plots mean task success (± std over tasks) against object position noise in mm, one line per label.

  `sweeps` maps a label to its eval documents at several `noise_mm`.
  """
  if not sweeps:
    raise MyoDexError("no noise sweeps to plot")
  fig = Figure(figsize=(6, 4), layout="constrained")
  ax = fig.subplots()
  for label, docs in sweeps.items():
    levels, mean, std = noise_curve(label, docs)
    (line,) = ax.plot(levels, mean, marker="o", label=label)
    ax.fill_between(levels, np.clip(mean - std, 0, 1), np.clip(mean + std, 0, 1), color=line.get_color(), alpha=0.2)
  ax.set_xlabel("noise in the observed object position (mm)")
  ax.set_ylabel("success")
  ax.set_ylim(0, 1.05)
  ax.set_title("Robustness to observation noise")
  ax.legend()
  return save_figure(fig, path)


def sweeps_by_label(docs: list[dict]) -> dict[str, list[dict]]:
  """Groups eval documents by their `label`, in first-seen order."""
  sweeps: dict[str, list[dict]] = {}
  for doc in docs:
    sweeps.setdefault(doc["label"], []).append(doc)
  return sweeps


@dataclass
class NoiseArgs:
  """Arguments of the noise plot."""

  evals: tuple[Path, ...]
  """Eval JSON files of the sweep(s); their `label` groups them into lines."""
  out: Path = Path("runs/noise.png")


def main(args: NoiseArgs) -> Path:
  """Plots the noise sweeps of the given eval files."""
  return plot_noise_sweep(sweeps_by_label([load_eval(path) for path in args.evals]), args.out)
