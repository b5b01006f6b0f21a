"""Muscle synergies of rollouts: non-negative matrix factorisation, VAF and similarity between tasks.

The paper's synergy probing (its §A.4): play a policy for 5 rollouts per task, stack the 39 muscle
activations (values in [0, 1]) over time into A (39, T), and factorise A ≈ W H with scikit-learn's NMF.
The columns of W (39, n) are the synergies, H (n, T) their activation over time. The variance accounted for
is VAF = 100 (1 - ‖A - WH‖²_F / ‖A‖²_F). Two synergies are similar when their cosine similarity is at least
0.8. Fig. A.8 plots VAF against the number of synergies; Fig. A.4 compares 12 synergies between tasks.

Activation files (the input of `main`) are `.npz` archives, one per checkpoint, with one array per task:
the key is the task's name (`cup-drink1`) and the array holds `act: (nrollout, T, na)`.
"""

from __future__ import annotations

import json
import re
import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from matplotlib.figure import Figure
from scipy.optimize import linear_sum_assignment
from sklearn.decomposition import NMF
from sklearn.exceptions import ConvergenceWarning

from myodex_warp.errors import MyoDexError

MAX_ITER = 1000
SYNERGY_FORMAT = "myodex-synergy/1"
VAF_LINES = (90.0, 95.0)


def vaf(A: np.ndarray, W: np.ndarray, H: np.ndarray) -> float:
  """Variance accounted for, in percent, of `A: (na, T)` by `W: (na, n)` times `H: (n, T)`."""
  return float(100.0 * (1.0 - np.sum((A - W @ H) ** 2) / np.sum(A**2)))


def _check_activations(act: np.ndarray, n: int) -> np.ndarray:
  """Returns `act: (na, T)` as float64 after checking that NMF with `n` synergies is defined on it."""
  act = np.asarray(act, dtype=np.float64)
  if act.ndim != 2:
    raise MyoDexError(f"muscle activations must be a matrix (na, T); got shape {act.shape}")
  if not np.all(np.isfinite(act)):
    raise MyoDexError("muscle activations contain NaN or infinite values")
  if np.any(act < 0):
    raise MyoDexError(f"muscle activations must be non-negative; the smallest is {act.min():g}")
  if not np.any(act > 0):
    raise MyoDexError("muscle activations are all zero: no synergy can explain them (VAF is undefined)")
  if not 1 <= n <= min(act.shape):
    raise MyoDexError(f"number of synergies {n} must be between 1 and min(na, T) = {min(act.shape)} for shape {act.shape}")
  return act


def _column_norms(W: np.ndarray) -> np.ndarray:
  """Norms of the columns of `W: (na, n)`, shape (n,), with 1 for a zero column so that it stays zero."""
  norms = np.linalg.norm(W, axis=0)
  norms[norms == 0] = 1.0
  return norms


def _normalised(W: np.ndarray, H: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
  """Scales the columns of `W: (na, n)` to unit norm and the rows of `H: (n, T)` inversely, keeping WH."""
  norms = _column_norms(W)
  return W / norms, H * norms[:, None]


def _nmf(act: np.ndarray, n: int, seed: int, W0: np.ndarray | None = None, H0: np.ndarray | None = None):
  """Fits `n` synergies to `act: (na, T)`, from NNDSVDa or, when given, from `W0: (na, n)`, `H0: (n, T)`.

  Returns (W (na, n) with unit columns, H (n, T), VAF).
  """
  model = NMF(n_components=n, init="nndsvda" if W0 is None else "custom", max_iter=MAX_ITER, random_state=seed)
  # Slow convergence of the last digits is common on real activations; the VAF returned measures the fit
  # actually reached, so the warning adds nothing but noise over hundreds of fits.
  with warnings.catch_warnings():
    warnings.simplefilter("ignore", ConvergenceWarning)
    W = model.fit_transform(act, W=W0, H=H0)
  W, H = _normalised(W, model.components_)
  return W, H, vaf(act, W, H)


def fit_synergies(act: np.ndarray, n: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray, float]:
  """Extracts `n` muscle synergies from `act: (na, T)`, non-negative activations stacked over rollouts.

  NMF from scikit-learn (NNDSVDa initialisation, coordinate descent, up to 1000 iterations, `random_state=seed`).
  Returns `W: (na, n)` whose unit-norm columns are the synergies, `H: (n, T)` rescaled so that WH is NMF's
  reconstruction, and the VAF of that reconstruction in percent.
  """
  return _nmf(_check_activations(act, n), n, seed)


def _extended(act: np.ndarray, W: np.ndarray, H: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
  """Starting point for n + 1 synergies from a fit of n: `W: (na, n)`, `H: (n, T)` plus one component.

  The new component is the leading singular pair of the positive part of the residual, scaled by the
  least-squares factor (at least 0), so the start reconstructs `act: (na, T)` at least as well as the fit of n.
  """
  residual = act - W @ H
  u, s, vt = np.linalg.svd(np.maximum(residual, 0.0), full_matrices=False)
  if s[0] == 0:
    # The fit nowhere falls short of the activations: the new synergy starts without activation.
    w, h = np.full(act.shape[0], act.shape[0] ** -0.5), np.zeros(act.shape[1])
  else:
    # The leading singular vectors of a non-negative matrix can be taken non-negative (Perron-Frobenius);
    # the absolute value picks that sign.
    w, h = np.abs(u[:, 0]), np.abs(vt[0])
    h *= max(float(w @ residual @ h) / float(h @ h), 0.0)
  return np.column_stack([W, w]), np.vstack([H, h])


def _synergy_path(act: np.ndarray, max_synergies: int, seed: int) -> list[tuple[np.ndarray, np.ndarray, float]]:
  """Fits 1 to `max_synergies` synergies to `act: (na, T)`; element n - 1 is the fit (W, H, VAF) of n.

  Independent fits of each n can land in local minima and give a VAF curve that falls as n grows. Each n
  therefore keeps the better of the independent NNDSVDa fit and a fit started from the n - 1 solution plus
  one residual component (`_extended`): coordinate descent never increases the error from its start, so the
  curve is non-decreasing, and no point is worse than the independent fit.
  """
  act = _check_activations(act, max_synergies)
  fits: list[tuple[np.ndarray, np.ndarray, float]] = []
  for n in range(1, max_synergies + 1):
    candidates = [_nmf(act, n, seed)]
    if fits:
      candidates.append(_nmf(act, n, seed, *_extended(act, *fits[-1][:2])))
    fits.append(max(candidates, key=lambda fit: fit[2]))
  return fits


def vaf_curve(act: np.ndarray, max_synergies: int = 20, seed: int = 0) -> np.ndarray:
  """VAF in percent of 1 to `max_synergies` synergies of `act: (na, T)`: shape (max_synergies,), non-decreasing."""
  return np.array([fit[2] for fit in _synergy_path(act, max_synergies, seed)])


def synergy_similarity(W1: np.ndarray, W2: np.ndarray) -> np.ndarray:
  """Cosine similarity of the columns of `W1: (na, n1)` and `W2: (na, n2)`: shape (n1, n2).

  A zero column has similarity 0 with everything.
  """
  W1, W2 = np.asarray(W1, dtype=np.float64), np.asarray(W2, dtype=np.float64)
  if W1.ndim != 2 or W2.ndim != 2 or W1.shape[0] != W2.shape[0]:
    raise MyoDexError(f"synergy matrices must be (na, n) with the same na; got shapes {W1.shape} and {W2.shape}")
  return (W1 / _column_norms(W1)).T @ (W2 / _column_norms(W2))


def _matching(W1: np.ndarray, W2: np.ndarray) -> np.ndarray:
  """Cosines of the optimal one-to-one matching of the columns of `W1: (na, n1)` to those of `W2: (na, n2)`.

  Shape (min(n1, n2),): the matching maximises the summed cosine (Hungarian algorithm).
  """
  similarity = synergy_similarity(W1, W2)
  rows, cols = linear_sum_assignment(-similarity)
  return similarity[rows, cols]


def shared_synergies(W1: np.ndarray, W2: np.ndarray, threshold: float = 0.8) -> int:
  """Number of synergies of `W1: (na, n1)` shared with `W2: (na, n2)`.

  Each synergy of W1 is paired with a distinct synergy of W2 by the one-to-one assignment that maximises the
  summed cosine similarity (`scipy.optimize.linear_sum_assignment`); the count is the number of pairs whose
  cosine is at least `threshold` (the paper's 0.8). The one-to-one matching keeps a single synergy of W2 from
  being counted for several of W1, so the count is symmetric and at most min(n1, n2).
  """
  return int(np.sum(_matching(W1, W2) >= threshold))


def _activation_matrix(task: str, act: np.ndarray) -> np.ndarray:
  """Stacks `act: (nrollout, T, na)` of `task` into the NMF input (na, nrollout * T)."""
  act = np.asarray(act)
  if act.ndim != 3:
    raise MyoDexError(f"activations of task {task!r} must have shape (nrollout, T, na); got {act.shape}")
  return act.reshape(-1, act.shape[2]).T


def analyse(
  activations: dict[str, np.ndarray], n_synergies: int = 12, max_synergies: int = 20, threshold: float = 0.8, seed: int = 0
) -> dict:
  """Synergy analysis of one checkpoint, as a JSON-able dict.

  `activations` maps a task name to `act: (nrollout, T, na)`; the rollouts of a task are concatenated in time.
  The result holds
    tasks:        task names, in the order of `activations`
    per_task:     per task: `vaf_curve` (max_synergies,), `vaf` of n_synergies, `W` (na, n_synergies) as
                  nested lists, `samples` (nrollout * T)
    shared:       (ntask, ntask) number of shared synergies (`shared_synergies` at `threshold`)
    cosine:       (ntask, ntask) mean cosine of the optimally matched synergy pairs
    mean_shared, std_shared: over the pairs of distinct tasks (the paper's Fig. A.4 numbers); null for one task
  and the parameters n_synergies, max_synergies, threshold and seed.
  """
  if not activations:
    raise MyoDexError("no task activations to analyse")
  if not 1 <= n_synergies <= max_synergies:
    raise MyoDexError(f"n_synergies ({n_synergies}) must be between 1 and max_synergies ({max_synergies})")
  matrices = {task: _activation_matrix(task, act) for task, act in activations.items()}
  muscles = {task: A.shape[0] for task, A in matrices.items()}
  if len(set(muscles.values())) > 1:
    raise MyoDexError(f"tasks have different numbers of muscles: {muscles}")
  tasks = list(matrices)
  per_task, synergies = {}, {}
  for task in tasks:
    path = _synergy_path(matrices[task], max_synergies, seed)
    W, _, fit_vaf = path[n_synergies - 1]
    synergies[task] = W
    per_task[task] = {
      "vaf_curve": [fit[2] for fit in path],
      "vaf": fit_vaf,
      "W": W.tolist(),
      "samples": int(matrices[task].shape[1]),
    }
  matched = [[_matching(synergies[a], synergies[b]) for b in tasks] for a in tasks]
  shared = [[int(np.sum(m >= threshold)) for m in row] for row in matched]
  off_diagonal = [shared[i][j] for i in range(len(tasks)) for j in range(len(tasks)) if i != j]
  return {
    "n_synergies": n_synergies,
    "max_synergies": max_synergies,
    "threshold": threshold,
    "seed": seed,
    "tasks": tasks,
    "per_task": per_task,
    "shared": shared,
    "cosine": [[float(m.mean()) for m in row] for row in matched],
    "mean_shared": float(np.mean(off_diagonal)) if off_diagonal else None,
    "std_shared": float(np.std(off_diagonal)) if off_diagonal else None,
  }


def plot_vaf(results: dict[str, dict], path: str | Path) -> Path:
  """VAF against the number of synergies, one line per checkpoint label (the paper's Fig. A.8).

  `results` maps a label to an `analyse` result; each line is the mean over its tasks with a ± std band.
  Dashed lines mark 90 % and 95 %.
  """
  if not results:
    raise MyoDexError("no synergy results to plot")
  fig = Figure(figsize=(6, 4), layout="constrained")
  ax = fig.subplots()
  for label, result in results.items():
    curves = np.array([result["per_task"][task]["vaf_curve"] for task in result["tasks"]])
    mean, std = curves.mean(axis=0), curves.std(axis=0)
    x = np.arange(1, curves.shape[1] + 1)
    (line,) = ax.plot(x, mean, marker="o", markersize=3, label=f"{label} ({len(result['tasks'])} tasks)")
    ax.fill_between(x, mean - std, mean + std, color=line.get_color(), alpha=0.2)
  for level in VAF_LINES:
    ax.axhline(level, color="gray", linestyle="--", linewidth=0.8)
  ax.set_xlabel("number of synergies")
  ax.set_ylabel("VAF (%)")
  ax.set_title("Variance of muscle activations accounted for")
  ax.legend()
  return save_figure(fig, path)


def plot_similarity(result: dict, path: str | Path, title: str = "") -> Path:
  """Heat map of the number of synergies shared between each pair of tasks (the paper's Fig. A.4).

  `result` is one `analyse` result; the cells show `shared` (ntask, ntask).
  """
  shared = np.array(result["shared"])
  tasks = result["tasks"]
  size = 2.5 + 0.45 * len(tasks)
  fig = Figure(figsize=(size + 1, size), layout="constrained")
  ax = fig.subplots()
  image = ax.imshow(shared, cmap="viridis", vmin=0, vmax=result["n_synergies"])
  for (i, j), count in np.ndenumerate(shared):
    ax.text(j, i, str(count), ha="center", va="center", color="white" if count < result["n_synergies"] / 2 else "black")
  ax.set_xticks(range(len(tasks)), tasks, rotation=90)
  ax.set_yticks(range(len(tasks)), tasks)
  heading = f"shared synergies (cos ≥ {result['threshold']})"
  heading = f"{title}: {heading}" if title else heading.capitalize()
  if result["mean_shared"] is not None:
    heading += f"\n{result['mean_shared']:.2f} ± {result['std_shared']:.2f} between distinct tasks"
  ax.set_title(heading, fontsize=9)
  fig.colorbar(image, ax=ax, label=f"shared of {result['n_synergies']} synergies")
  return save_figure(fig, path)


def save_figure(fig: Figure, path: str | Path) -> Path:
  """Saves `fig` as a PNG at `path`, creating its folder."""
  path = Path(path)
  path.parent.mkdir(parents=True, exist_ok=True)
  fig.savefig(path, dpi=120)
  return path


def _file_label(label: str) -> str:
  return re.sub(r"[^A-Za-z0-9._-]+", "_", label)


def write_synergy_report(results: dict[str, dict], out_dir: str | Path) -> list[Path]:
  """Writes `synergy.json` (all results), `vaf.png` and `similarity_<label>.png` per label into `out_dir`.

  Characters of a label other than letters, digits, `.`, `_` and `-` become `_` in its file name.
  Returns the written paths.
  """
  out_dir = Path(out_dir)
  names = {label: _file_label(label) for label in results}
  if len(set(names.values())) < len(names):
    raise MyoDexError(f"checkpoint labels {sorted(results)} give clashing file names {sorted(names.values())}; rename them")
  out_dir.mkdir(parents=True, exist_ok=True)
  summary = out_dir / "synergy.json"
  summary.write_text(json.dumps({"format": SYNERGY_FORMAT, "results": results}, indent=1))
  written = [summary, plot_vaf(results, out_dir / "vaf.png")]
  for label, result in results.items():
    written.append(plot_similarity(result, out_dir / f"similarity_{names[label]}.png", label))
  return written


def load_activations(path: str | Path) -> dict[str, np.ndarray]:
  """Reads an activation file: an `.npz` with one `act: (nrollout, T, na)` array per task name."""
  path = Path(path)
  try:
    with np.load(path) as archive:
      activations = {task: archive[task] for task in archive.files}
  except (OSError, ValueError) as error:
    expected = "expected an .npz of task name -> (nrollout, T, na)"
    raise MyoDexError(f"{path}: cannot read muscle activations ({error}); {expected}") from None
  if not activations:
    raise MyoDexError(f"{path}: holds no task activations")
  return activations


@dataclass
class SynergyArgs:
  """Arguments of the synergy analysis."""

  activations: tuple[Path, ...]
  """Activation files (`.npz`, task name -> (nrollout, T, na)), one per checkpoint."""
  labels: tuple[str, ...] = ()
  """A label per activation file, for legends and file names; the file stems by default."""
  out: Path = Path("runs/synergy")
  """Folder for synergy.json, vaf.png and similarity_<label>.png."""
  n_synergies: int = 12
  max_synergies: int = 20
  threshold: float = 0.8
  """Cosine similarity at which two synergies count as shared."""
  seed: int = 0


def main(args: SynergyArgs) -> list[Path]:
  """Analyses each activation file and writes the synergy report."""
  labels = args.labels or tuple(Path(p).stem for p in args.activations)
  if len(labels) != len(args.activations):
    raise MyoDexError(f"{len(labels)} labels given for {len(args.activations)} activation files; give one per file or none")
  if len(set(labels)) < len(labels):
    raise MyoDexError(f"checkpoint labels must be distinct; got {list(labels)}")
  results = {
    label: analyse(load_activations(path), args.n_synergies, args.max_synergies, args.threshold, args.seed)
    for label, path in zip(labels, args.activations)
  }
  return write_synergy_report(results, args.out)
