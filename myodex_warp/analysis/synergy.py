"""Muscle synergies of rollouts: non-negative matrix factorisation, VAF and similarity between tasks.

The paper's synergy probing (its §A.4): play a policy for 5 rollouts per task, stack the 39 muscle
activations (values in [0, 1]) over time into A (39, T), and factorise A ≈ W H with scikit-learn's NMF.
The columns of W (39, n) are the synergies, H (n, T) their activation over time. The variance accounted for
is VAF = 100 (1 - ‖A - WH‖²_F / ‖A‖²_F). Two synergies are similar when their cosine similarity is at least
0.8. Fig. A.8 plots VAF against the number of synergies; Fig. A.4 compares 12 synergies between tasks.

`myodex synergy` (`main`) records the activations itself: for each checkpoint (or the `random` or `zero`
policy) it plays `rollouts` episodes per task, one world each, with the deterministic policy, and keeps each
world's first episode (`record_activations`). Activation files recorded elsewhere can be analysed too: `.npz`
archives, one per checkpoint, with one array per task: the key is the task's name (`cup-drink1`) and the
array holds `act: (nrollout, T, na)`.
"""

from __future__ import annotations

import dataclasses
import json
import re
import warnings
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from matplotlib.figure import Figure
from scipy.optimize import linear_sum_assignment
from sklearn.decomposition import NMF
from sklearn.exceptions import ConvergenceWarning

from myodex_warp.errors import MyoDexError
from myodex_warp.figures import save_figure

MAX_ITER = 1000
SYNERGY_FORMAT = "myodex-synergy/1"
VAF_LINES = (90.0, 95.0)
POLICIES = ("random", "zero")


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


def _rollouts(task: str, act: np.ndarray | Sequence[np.ndarray]) -> list[np.ndarray]:
  """The rollouts of `task`, each `(T_i, na)`, from `act: (nrollout, T, na)` or a list of rollouts."""
  # A list is taken as it is: np.ndim would try to stack rollouts of different lengths.
  rollouts = [np.asarray(a) for a in act] if isinstance(act, list) or np.ndim(act) > 0 else []
  if not rollouts or any(a.ndim != 2 for a in rollouts) or len({a.shape[1] for a in rollouts}) > 1:
    shapes = [a.shape for a in rollouts] or np.shape(act)
    raise MyoDexError(f"activations of task {task!r} must be (nrollout, T, na) or rollouts (T_i, na) of one na; got {shapes}")
  return rollouts


def analyse(
  activations: dict[str, np.ndarray | Sequence[np.ndarray]],
  n_synergies: int = 12,
  max_synergies: int = 20,
  threshold: float = 0.8,
  seed: int = 0,
) -> dict:
  """Synergy analysis of one checkpoint, as a JSON-able dict.

  `activations` maps a task name to `act: (nrollout, T, na)` or to a list of rollouts `(T_i, na)` of any
  lengths; the rollouts of a task are concatenated in time. The result holds
    tasks:        task names, in the order of `activations`
    per_task:     per task: `vaf_curve` (max_synergies,), `vaf` of n_synergies, `W` (na, n_synergies) as
                  nested lists, `samples` (sum of T_i), `rollout_steps` (T_i per rollout)
    shared:       (ntask, ntask) number of shared synergies (`shared_synergies` at `threshold`)
    cosine:       (ntask, ntask) mean cosine of the optimally matched synergy pairs
    mean_shared, std_shared: over the pairs of distinct tasks (the paper's Fig. A.4 numbers); null for one task
  and the parameters n_synergies, max_synergies, threshold and seed.
  """
  if not activations:
    raise MyoDexError("no task activations to analyse")
  if not 1 <= n_synergies <= max_synergies:
    raise MyoDexError(f"n_synergies ({n_synergies}) must be between 1 and max_synergies ({max_synergies})")
  rollouts = {task: _rollouts(task, act) for task, act in activations.items()}
  matrices = {task: np.concatenate(parts).T for task, parts in rollouts.items()}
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
      "rollout_steps": [len(a) for a in rollouts[task]],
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


def record_activations(
  policy: str, tasks: Sequence[str] = (), rollouts: int = 5, device: str = "cpu", seed: int = 0, cache_dir: str | None = None
) -> tuple[dict[str, list[np.ndarray]], int]:
  """Muscle activations of `policy` over `rollouts` episodes per task: (task -> [act (T_i, na)], episode length).

  `policy` is a checkpoint (`.pt`), whose deterministic actor plays in the environment it was trained in, or
  `random` / `zero` in the default environment. `tasks` (names or splits) default to the checkpoint's tasks,
  or `pretrain14` for random and zero. Each rollout is the first episode of its own world from the task's
  pre-grasp; one that terminated early is shorter than the episode length (`first_episodes`).
  """
  # Imported here so that analysing activation files needs neither torch nor the simulator.
  from myodex_warp.envs.config import EnvCfg
  from myodex_warp.envs.myodex_env import MyoDexEnv
  from myodex_warp.tasks import registry
  from myodex_warp.training.rollout import first_episodes, make_policy
  from myodex_warp.training.runner import env_cfg_from_infos, load_checkpoint

  if rollouts < 1:
    raise MyoDexError(f"rollouts is {rollouts}; record at least 1 rollout per task")
  overrides = {"cache_dir": cache_dir} if cache_dir else {}
  if policy in POLICIES:
    base = EnvCfg(seed=seed, **overrides)
  elif Path(policy).suffix == ".pt":
    infos = load_checkpoint(policy)["infos"]
    base = env_cfg_from_infos(infos, **overrides)
    tasks = tasks or infos["tasks"]
  else:
    raise MyoDexError(f"unknown policy {policy!r}; accepted: {', '.join(POLICIES)}, or a checkpoint file (.pt)")
  names = tuple(t.name for t in registry.resolve(tuple(tasks) or base.tasks))
  env = MyoDexEnv(dataclasses.replace(base, tasks=names, num_envs=rollouts * len(names), device=device))
  recorded: dict[str, list[np.ndarray]] = {name: [] for name in env.task_names}
  for task, act in zip(env.world_task_np, first_episodes(env, make_policy(env, policy, seed=seed))):
    recorded[env.task_names[task]].append(act)
  return recorded, env.cfg.episode_length


@dataclass
class SynergyArgs:
  """Muscle synergies of policies: VAF curves (Fig. A.8) and synergies shared between tasks (Fig. A.4)."""

  checkpoint: tuple[str, ...] = ()
  """Checkpoints (.pt) whose deterministic policies are recorded and compared."""
  policy: tuple[str, ...] = ()
  """Untrained baselines to record as well: random, zero (labelled by that name)."""
  activations: tuple[Path, ...] = ()
  """Activation files recorded elsewhere (`.npz`, task name -> (nrollout, T, na)), one per checkpoint."""
  labels: tuple[str, ...] = ()
  """A label per checkpoint, policy and activation file, in that order, for legends and file names.
  Default: `<run dir>/<checkpoint stem>`, the policy's name, the file's stem."""
  tasks: tuple[str, ...] = ()
  """Tasks or splits to record (default: each checkpoint's own tasks; pretrain14 for random and zero)."""
  rollouts: int = 5
  """Recorded episodes per task, one world each."""
  device: str = "cpu"
  cache_dir: str | None = None
  out: Path = Path("runs/synergy")
  """Folder for synergy.json, vaf.png and similarity_<label>.png."""
  n_synergies: int = 12
  max_synergies: int = 20
  threshold: float = 0.8
  """Cosine similarity at which two synergies count as shared."""
  seed: int = 0
  """Seed of NMF, of the random policy and of its environment."""


def _recorded(args: SynergyArgs, policy: str, label: str) -> dict[str, list[np.ndarray]]:
  """Records `policy` for `main` and says when episodes ended early, as their activations are kept shorter."""
  activations, length = record_activations(policy, args.tasks, args.rollouts, args.device, args.seed, args.cache_dir)
  steps = [len(a) for rollouts in activations.values() for a in rollouts]
  short = [n for n in steps if n < length]
  if short:
    print(
      f"{label}: {len(short)} of {len(steps)} episodes terminated early (shortest {min(short)} of {length} steps); "
      "their activations are kept up to the termination"
    )
  return activations


def main(args: SynergyArgs) -> list[Path]:
  """Records each checkpoint and policy, reads each activation file, and writes one synergy report of all."""
  unknown = [p for p in args.policy if p not in POLICIES]
  if unknown:
    raise MyoDexError(f"unknown policy {unknown[0]!r} for --policy; accepted: {', '.join(POLICIES)} (checkpoints go to --checkpoint)")
  sources = [*args.checkpoint, *args.policy, *args.activations]
  if not sources:
    raise MyoDexError("nothing to analyse; give --checkpoint CKPT..., --policy random|zero or --activations FILE.npz...")
  defaults = [f"{Path(c).parent.name}/{Path(c).stem}" for c in args.checkpoint] + list(args.policy)
  labels = args.labels or tuple(defaults + [Path(p).stem for p in args.activations])
  if len(labels) != len(sources):
    raise MyoDexError(f"{len(labels)} labels given for {len(sources)} checkpoints, policies and activation files; give one each or none")
  if len(set(labels)) < len(labels):
    raise MyoDexError(f"checkpoint labels must be distinct; got {list(labels)}")
  recorded = len(args.checkpoint) + len(args.policy)
  results = {}
  for i, (label, source) in enumerate(zip(labels, sources)):
    activations = _recorded(args, str(source), label) if i < recorded else load_activations(source)
    results[label] = analyse(activations, args.n_synergies, args.max_synergies, args.threshold, args.seed)
  return write_synergy_report(results, args.out)
