"""`myodex parity`: whether a physics setting that changes the dynamics moves a policy's task metrics.

A setting such as a lower `opt.ccd_iterations` or one contact per convex pair (`PhysicsCfg.multiccd` off)
makes the physics faster but not bit-identical, so it is
accepted only when the task metrics do not move: same policy, same seeds, success within noise. The
deterministic evaluation of `myodex eval` (the Gaussian's mean from fixed pre-grasps) has no noise to compare
a difference against, so this check runs the checkpoint's stochastic policy instead. For every seed it calls
`torch.manual_seed(seed)` and runs one full episode per world (`episodes` worlds per task) with actions
sampled from the Gaussian, once with the baseline setting and once with the candidate, each on an
environment of its own.

For each metric (success, error, orientation; the mean over tasks) it reports the mean over seeds of each
setting, the difference candidate - baseline and its standard error sqrt(var_b / K + var_c / K) from the
sample variances over the K seeds; the difference is within noise when |diff| <= 2 se. The verdict `parity`
holds when all three are and no physics buffer overflowed under either setting: an overflow drops contacts or
constraint rows, so those metrics say nothing of the setting (`overflowed`, per setting and per run). The
document (`"format": "myodex-parity/2"`) also holds every run's per-task metrics, the same comparison for each
metric of each task (`task_metrics[metric][task]`; the verdict reads only the means over tasks, but a setting
that moves one object shows there first), the wall-clock seconds of each setting, its constraint rows a world
(`njmax`: both settings get the larger of the checkpoint's `njmax` and `multiccd_njmax`) and each run's buffer
peaks (`buffers`). Format 1 had the per-task comparison of success alone, as `task_success`.
"""

from __future__ import annotations

import dataclasses
import json
import math
import statistics
import time
from dataclasses import dataclass
from pathlib import Path

import torch

from myodex_warp.envs.config import EnvCfg
from myodex_warp.envs.myodex_env import MyoDexEnv
from myodex_warp.errors import MyoDexError
from myodex_warp.files import atomic_write_text
from myodex_warp.sim.physics import PhysicsCfg
from myodex_warp.tasks import registry
from myodex_warp.training.evaluate import load_policy, run_episodes
from myodex_warp.training.runner import env_cfg_from_infos, load_checkpoint

PARITY_FORMAT = "myodex-parity/2"
SETTINGS = ("baseline", "candidate")
METRICS = ("success", "error", "orientation")
# The per-task columns: metric, heading, scale, decimals and width. Success is a fraction of steps that a policy
# barely trained keeps near 1e-4, so it needs five decimals to show a difference at all.
TASK_COLUMNS = (
  ("success", "success", 1.0, 5, 20),
  ("error", "error (mm)", 1e3, 2, 16),
  ("orientation", "orientation", 1.0, 4, 18),
)


@dataclass
class ParityArgs:
  """Compare a checkpoint's stochastic policy under two physics settings (`opt.ccd_iterations`, multiccd), seed by seed."""

  checkpoint: str
  ccd_iterations: int | None = None
  """The candidate's `opt.ccd_iterations` (default: the model's own, 35)."""
  multiccd: bool = True
  """The candidate's `PhysicsCfg.multiccd`: several contacts per touching convex pair, or one (`--no-multiccd`)."""
  multiccd_objects: tuple[str, ...] = ()
  """With `--no-multiccd`, the candidate's objects that keep several contacts per pair (`PhysicsCfg.multiccd_objects`)."""
  baseline_ccd_iterations: int | None = None
  """The baseline's `opt.ccd_iterations` (default: the model's own, 35)."""
  baseline_multiccd: bool = True
  """The baseline's `PhysicsCfg.multiccd`."""
  tasks: tuple[str, ...] = ()
  """Tasks or splits (default: the tasks the checkpoint was trained on)."""
  episodes: int = 10
  """Worlds per task; each runs one full episode per seed and setting."""
  seeds: tuple[int, ...] = (0, 1, 2, 3)
  """Seeds of the action sampling; at least 2, for the seed-to-seed noise."""
  episode_length: int | None = None
  """Control steps per episode (default: the checkpoint's environment's)."""
  device: str = "cpu"
  targets: str = ""
  """`reachable` or `myosuite` (default: the checkpoint's; another setting warns)."""
  out: str | None = None
  """JSON output (default: parity_<candidate>.json beside the checkpoint, e.g. parity_ccd12_nomulticcd.json)."""


def physics_overrides(args: ParityArgs, physics: PhysicsCfg) -> dict[str, dict]:
  """The physics overrides of each setting: `ccd_iterations` (None: the model's own), `multiccd` and the
  objects that keep it (the candidate's alone), and every world's constraint rows.

  `physics` is the checkpoint's. Its run may have sized the rows of its several-contact worlds apart
  (`multiccd_njmax`); here every world of both settings gets the larger of its two sizes, so that neither
  setting overflows where the run did not. The buffers' sizes change no physics while nothing overflows.
  """
  rows = {"njmax": max(physics.njmax, physics.multiccd_njmax or 0), "multiccd_njmax": None}
  return {
    "baseline": {
      "ccd_iterations": args.baseline_ccd_iterations,
      "multiccd": args.baseline_multiccd,
      "multiccd_objects": (),
      **rows,
    },
    "candidate": {
      "ccd_iterations": args.ccd_iterations,
      "multiccd": args.multiccd,
      "multiccd_objects": tuple(args.multiccd_objects),
      **rows,
    },
  }


def default_out(args: ParityArgs) -> Path:
  """parity_<candidate>.json beside the checkpoint: `ccd<N>` when ccd_iterations is set, `nomulticcd` when off,
  `multiccd-<object>` for each of `multiccd_objects`."""
  parts = ([f"ccd{args.ccd_iterations}"] if args.ccd_iterations is not None else []) + ([] if args.multiccd else ["nomulticcd"])
  parts += [f"multiccd-{o}" for o in args.multiccd_objects]
  return Path(args.checkpoint).parent / f"parity_{'_'.join(parts) or 'default'}.json"


def check_args(args: ParityArgs) -> None:
  """Raises MyoDexError for a setting, seed list or size that the check cannot run with."""
  for name in ("ccd_iterations", "baseline_ccd_iterations"):
    value = getattr(args, name)
    if value is not None and value < 1:
      raise MyoDexError(f"{name} is {value}; give at least 1, or leave it unset for the model's own (35)")
  if len(set(args.seeds)) != len(args.seeds):
    raise MyoDexError(f"seeds {list(args.seeds)} repeat a seed; give distinct seeds, e.g. --seeds 0 1 2 3")
  if len(args.seeds) < 2:
    raise MyoDexError(f"seeds {list(args.seeds)} give no seed-to-seed noise; give at least 2 seeds, e.g. --seeds 0 1 2 3")
  if args.episodes < 1:
    raise MyoDexError(f"episodes is {args.episodes}; run at least 1 episode per task")
  if args.episode_length is not None and args.episode_length < 1:
    raise MyoDexError(f"episode_length is {args.episode_length}; give at least 1 control step, or leave it unset")


def make_env(cfg: EnvCfg, overrides: dict) -> MyoDexEnv:
  """An environment of `cfg` with the physics `overrides` of one setting, its first control step already taken.

  The first step compiles MuJoCo Warp's kernels and captures the CUDA graph; taking it here keeps that one-off
  cost out of the setting's wall-clock time.
  """
  env = MyoDexEnv(dataclasses.replace(cfg, physics=dataclasses.replace(cfg.physics, **overrides)))
  env.step(torch.zeros(env.num_envs, env.num_actions, device=env.device))
  return env


def task_rows(metrics: dict[str, dict[str, float]], names: tuple[str, ...]) -> dict[str, dict[str, float]]:
  """The per-task success, error, orientation and episode count of one run, in task order."""
  return {name: {**{key: metrics[name][key] for key in METRICS}, "episodes": int(metrics[name]["episodes"])} for name in names}


def compare(baseline: list[float], candidate: list[float]) -> dict:
  """Means over seeds of one metric under both settings, their difference and its standard error.

  `baseline` and `candidate` hold one value per seed (K each); the standard error of the difference of the
  means is sqrt(var_b / K + var_c / K) with the sample variances over seeds.
  """
  k = len(baseline)
  diff = statistics.fmean(candidate) - statistics.fmean(baseline)
  se = math.sqrt(statistics.variance(baseline) / k + statistics.variance(candidate) / k)
  return {
    "baseline": statistics.fmean(baseline),
    "candidate": statistics.fmean(candidate),
    "diff": diff,
    "se": se,
    "within_noise": abs(diff) <= 2.0 * se,
  }


def summarise(runs: dict[str, list[dict]], names: tuple[str, ...]) -> tuple[dict, dict]:
  """Per metric the comparison of the task means, and per metric and task that of the task's values (see `compare`)."""
  def over_seeds(value) -> dict:
    return compare(*([value(run) for run in runs[setting]] for setting in SETTINGS))

  metrics = {key: over_seeds(lambda run: run["mean"][key]) for key in METRICS}
  tasks = {key: {name: over_seeds(lambda run: run["tasks"][name][key]) for name in names} for key in METRICS}
  return metrics, tasks


def parity(args: ParityArgs) -> dict:
  """Runs every seed under both settings and returns the parity document (see the module docstring)."""
  check_args(args)
  checkpoint = Path(args.checkpoint)
  data = load_checkpoint(checkpoint)
  infos = data["infos"]
  names = tuple(t.name for t in registry.resolve(tuple(args.tasks) or tuple(infos["tasks"])))
  overrides = {"episode_length": args.episode_length} if args.episode_length is not None else {}
  cfg = env_cfg_from_infos(infos, args.targets, tasks=names, num_envs=len(names) * args.episodes, device=args.device, **overrides)
  # The environment's observation-noise generator is not reseeded per run, so only a run without noise is
  # fixed by its seed alone; no noise is also the default level of `myodex eval`.
  cfg = dataclasses.replace(cfg, observations=dataclasses.replace(cfg.observations, noise_mm=0.0))
  requested = physics_overrides(args, cfg.physics)
  # One environment per setting serves every seed: `run_episodes` resets every world.
  envs = {setting: make_env(cfg, requested[setting]) for setting in SETTINGS}
  actor = load_policy(data, envs["baseline"], str(checkpoint))
  if actor.distribution is None:
    raise MyoDexError(f"{checkpoint}: the actor has no action distribution to sample from; give a PPO checkpoint, not a student's")
  runs: dict[str, list[dict]] = {setting: [] for setting in SETTINGS}
  # The settings alternate seed by seed, so a drift in the machine's speed affects both alike.
  for seed in args.seeds:
    for setting in SETTINGS:
      torch.manual_seed(seed)
      start = time.perf_counter()
      metrics = run_episodes(envs[setting], actor, stochastic=True)
      seconds = time.perf_counter() - start
      # Read after every run, as it clears the flags and peaks: each run is marked by its own overflows.
      overflow = envs[setting].physics.overflow()
      tasks = task_rows(metrics, names)
      mean = {key: statistics.fmean(row[key] for row in tasks.values()) for key in METRICS}
      run = {"seed": seed, "seconds": seconds, "overflowed": overflow.overflowed, "buffers": overflow.counts()}
      runs[setting].append({**run, "tasks": tasks, "mean": mean})
  metrics, task_metrics = summarise(runs, names)
  overflowed = {setting: any(run["overflowed"] for run in runs[setting]) for setting in SETTINGS}
  env = envs["baseline"]
  model_ccd = int(env.model.opt.ccd_iterations)
  return {
    "format": PARITY_FORMAT,
    "checkpoint": str(checkpoint),
    "tasks": list(names),
    "episodes": args.episodes,
    "episode_length": env.cfg.episode_length,
    "seeds": list(args.seeds),
    "device": env.device,
    "backend": env.backend,
    "settings": {
      setting: {
        "ccd_iterations": requested[setting]["ccd_iterations"] or model_ccd,
        "multiccd": requested[setting]["multiccd"],
        "multiccd_objects": list(requested[setting]["multiccd_objects"]),
        "njmax": requested[setting]["njmax"],
        "seconds": sum(run["seconds"] for run in runs[setting]),
        "runs": runs[setting],
      }
      for setting in SETTINGS
    },
    "metrics": metrics,
    "task_metrics": task_metrics,
    "overflowed": overflowed,
    "parity": all(metrics[key]["within_noise"] for key in METRICS) and not any(overflowed.values()),
  }


def describe(setting: dict) -> str:
  """One setting in words, e.g. `ccd_iterations 12, one contact per pair`."""
  contacts = "several contacts per pair" if setting["multiccd"] else "one contact per pair"
  if setting["multiccd_objects"]:
    contacts += f" (several for {', '.join(setting['multiccd_objects'])})"
  return f"ccd_iterations {setting['ccd_iterations']}, {contacts}"


def task_cell(row: dict, scale: float, digits: int) -> str:
  """One task's difference and standard error, e.g. `-0.72 (0.22)*`, starred when beyond 2 se."""
  return f"{row['diff'] * scale:+.{digits}f} ({row['se'] * scale:.{digits}f}){' ' if row['within_noise'] else '*'}"


def print_table(doc: dict) -> None:
  settings = doc["settings"]
  print(
    f"{describe(settings['baseline'])} (baseline) against {describe(settings['candidate'])} (candidate): "
    f"{len(doc['tasks'])} tasks x {doc['episodes']} episodes, seeds {','.join(map(str, doc['seeds']))}, {doc['backend']}"
  )
  print(f"{'metric':<12} {'baseline':>10} {'candidate':>10} {'diff':>10} {'se':>10}  within noise")
  for key, row in doc["metrics"].items():
    verdict = "yes" if row["within_noise"] else "NO"
    print(f"{key:<12} {row['baseline']:>10.4f} {row['candidate']:>10.4f} {row['diff']:>+10.4f} {row['se']:>10.4f}  {verdict}")
  print(f"{'seconds':<12} {settings['baseline']['seconds']:>10.2f} {settings['candidate']['seconds']:>10.2f}")
  print("per task, diff (se), * beyond 2 se; the verdict reads only the means over tasks above")
  print(f"  {'task':<24}" + "".join(f" {heading:>{width}}" for _, heading, _, _, width in TASK_COLUMNS))
  for name in doc["tasks"]:
    cells = [(task_cell(doc["task_metrics"][key][name], scale, digits), width) for key, _, scale, digits, width in TASK_COLUMNS]
    print(f"  {name:<24}" + "".join(f" {cell:>{width}}" for cell, width in cells))
  overflowed = [setting for setting, flag in doc["overflowed"].items() if flag]
  if overflowed:
    dropped = "contacts or constraint rows were dropped, so the verdict is NO"
    print(f"physics buffers overflowed under the {' and the '.join(overflowed)}: {dropped}")
  print(f"parity: {'yes' if doc['parity'] else 'NO'}")


def main(args: ParityArgs) -> dict:
  doc = parity(args)
  out = Path(args.out) if args.out is not None else default_out(args)
  out.parent.mkdir(parents=True, exist_ok=True)
  atomic_write_text(out, json.dumps(doc, indent=2))
  print_table(doc)
  print(out)
  return doc
