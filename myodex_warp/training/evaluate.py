"""Deterministic evaluation of a checkpoint: the actor's mean action, S/E/O/solved per task.

Each task gets `episodes` worlds that run one full episode from the task's pre-grasp; a world whose episode
ends early starts another, which counts when it finishes within the same `episode_length` steps. One
evaluation is made per noise level on the observed object position. The result is the eval document of
`myodex_warp.training.eval_format` (`"format": "myodex-eval/1"`), written to
`<out_dir>/<label>_noise<mm>mm.json` (default out_dir: `eval/` beside the checkpoint), for several checkpoints
of one environment to `<out_dir>/iter<N>/`. `myodex eval` also plots a sweep of several levels
(`myodex_warp.cli.eval_main`).
"""

from __future__ import annotations

import json
import re
from collections.abc import Sequence
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Annotated, NamedTuple

import torch
import tyro
from rsl_rl.models import MLPModel

from myodex_warp.envs.config import EnvCfg
from myodex_warp.envs.myodex_env import MyoDexEnv
from myodex_warp.envs.rsl_rl import RslRlVecEnv
from myodex_warp.errors import MyoDexError, unknown_value
from myodex_warp.files import atomic_write_text
from myodex_warp.tasks import registry
from myodex_warp.training.eval_format import EVAL_FORMAT, KINDS, SOLVED_SUCCESS
from myodex_warp.training.runner import build_actor, check_sizes, env_cfg_from_infos, load_checkpoint


def load_policy(data: dict, env: MyoDexEnv, where: str) -> MLPModel:
  """The checkpoint's actor in eval mode; its deterministic output is the Gaussian's mean."""
  infos = data["infos"]
  check_sizes(infos, env.obs_dims, where, env.num_actions)
  actor = build_actor(RslRlVecEnv(env).get_observations(), infos["actor_cfg"], infos["obs_groups"], env.num_actions).to(env.device)
  actor.load_state_dict(data["actor_state_dict"])
  return actor.eval()


def run_episodes(env: MyoDexEnv, actor: MLPModel, stochastic: bool = False) -> dict[str, dict[str, float]]:
  """Resets every world, runs the longest episode's steps; per-task metrics of each world's one episode (an
  episode that ends early is not followed by others that count).

  The actions are the Gaussian's mean, or with `stochastic` samples from it drawn from torch's global random
  number generator (seed it with `torch.manual_seed` for a repeatable run).
  """
  # The adapter reports (and so clears) the episode metrics once every `log_interval` steps: once, at the end.
  vec = RslRlVecEnv(env, log_interval=env.max_episode_length)
  counting, env.first_episodes_only = env.first_episodes_only, True
  try:
    obs = vec.reset()
    env.pop_metrics()
    with torch.inference_mode():
      for _ in range(env.max_episode_length):
        obs, _, _, _ = vec.step(actor(obs, stochastic_output=stochastic))
  finally:
    env.first_episodes_only = counting
  return vec.last_metrics


def eval_document(checkpoint: str, infos: dict, kind: str, label: str, episodes: int, noise_mm: float, env_cfg: EnvCfg, metrics: dict) -> dict:
  tasks = {
    name: {
      "success": row["success"],
      "error": row["error"],
      "orientation": row["orientation"],
      "solved": row["success"] >= SOLVED_SUCCESS,
      "lifted": row["lifted"],
      "episodes": int(row["episodes"]),
    }
    for name, row in metrics.items()
  }
  mean = lambda key: sum(t[key] for t in tasks.values()) / len(tasks)  # noqa: E731
  return {
    "format": EVAL_FORMAT,
    "checkpoint": checkpoint,
    "kind": kind,
    "label": label,
    "samples": int(infos["samples"]),
    "iterations": int(infos["iteration"]),
    "episodes": episodes,
    "noise_mm": float(noise_mm),
    "targets": env_cfg.targets,
    "actions": asdict(env_cfg.actions),
    "mount": asdict(env_cfg.mount),
    "tasks": tasks,
    "mean": {
      "success": mean("success"),
      "error": mean("error"),
      "orientation": mean("orientation"),
      "lifted": mean("lifted"),
      "solved": sum(t["solved"] for t in tasks.values()),
      "num_tasks": len(tasks),
    },
  }


def eval_dir(checkpoint: str | Path, out_dir: str | Path | None = None) -> Path:
  """Where the eval documents of `checkpoint` go: `out_dir`, or by default `eval/` beside the checkpoint."""
  return Path(out_dir) if out_dir else Path(checkpoint).parent / "eval"


def evaluate(checkpoint: str | Path, **options) -> dict[float, dict]:
  """Evaluates `checkpoint` on its tasks (or `tasks`) once per noise level; returns {noise_mm: eval document} and
  writes each document to `out_dir` (see the module docstring). `options` are `evaluate_checkpoints`'s."""
  return evaluate_checkpoints((checkpoint,), **options)[0].docs


class CheckpointEval(NamedTuple):
  """A checkpoint's eval documents, {noise_mm: document}, and the directory they were written to."""

  directory: Path
  docs: dict[float, dict]


def evaluate_checkpoints(
  checkpoints: Sequence[str | Path],
  tasks: Sequence[str] = (),
  episodes: int = 10,
  noise_mm: Sequence[float] = (0.0,),
  device: str = "cpu",
  kind: str = "",
  label: str = "",
  out_dir: str | Path | None = None,
  targets: str = "",
  nthread: int | None = None,
) -> list[CheckpointEval]:
  """Evaluates checkpoints of one environment (a run's, or runs' of one config) on `tasks` (default: the tasks
  they were trained on) once per noise level, in one environment built once: on a GPU its compilation and graph
  capture take longer than the episodes.

  `kind` defaults to each run's kind (student checkpoints are `student`), `label` to each run directory's name,
  `targets` to the checkpoints' (another setting warns). `nthread` sets the MuJoCo C backend's thread count
  (default: the checkpoints', every CPU core unless their training set fewer); the metrics do not depend on it.

  Each checkpoint's documents go to `iter<N>/` (N its training iteration) under its directory (`out_dir`, or
  `eval/` beside it), where `myodex study` finds every one, so that a run's checkpoints can be scored side by
  side and one chosen by what its policy does. A single checkpoint's go to the directory itself. Where several
  checkpoints of one run directory are scored together, their documents give each task's samples and
  iterations to solve (`mark_first_solved`). Returns one `CheckpointEval` per checkpoint, in their order.
  """
  if not checkpoints:
    raise MyoDexError("no checkpoint given; e.g. --checkpoint runs/<run>/latest.pt")
  if episodes < 1:
    raise MyoDexError(f"episodes is {episodes}; evaluate at least 1 episode per task")
  if not noise_mm:
    raise MyoDexError("no noise level given; e.g. --noise-mm 0 or --noise-mm 0,10,20,50,100")
  if any(level < 0 for level in noise_mm):
    raise MyoDexError(f"noise_mm {list(noise_mm)} has a negative level; give standard deviations in mm >= 0")
  checkpoints = [Path(c) for c in checkpoints]
  loaded = [load_checkpoint(c) for c in checkpoints]
  kinds = [kind or data["infos"]["kind"] for data in loaded]
  for run_kind in kinds:
    if run_kind not in KINDS:
      raise unknown_value("eval kind", run_kind, KINDS)

  def environment(infos: dict) -> EnvCfg:
    # Each checkpoint's own tasks where none are given, so that experts of different tasks are not compared
    # as one environment and scored on the first one's tasks.
    names = tuple(t.name for t in registry.resolve(tuple(tasks) or tuple(infos["tasks"])))
    cfg = env_cfg_from_infos(infos, targets, tasks=names, num_envs=len(names) * episodes, device=device)
    return cfg if nthread is None else replace(cfg, physics=replace(cfg.physics, nthread=nthread))

  env_cfg = environment(loaded[0]["infos"])
  for checkpoint, data in zip(checkpoints[1:], loaded[1:]):
    if environment(data["infos"]) != env_cfg:
      raise MyoDexError(
        f"checkpoint {checkpoint} was trained in another environment than {checkpoints[0]}; "
        "evaluate checkpoints of different environments in separate calls"
      )
  places = []
  for checkpoint, data in zip(checkpoints, loaded):
    where = eval_dir(checkpoint, out_dir)
    if len(checkpoints) > 1:
      where = where / f"iter{data['infos']['iteration']}"
    places.append((where, label or checkpoint.parent.name))
  for i, place in enumerate(places):
    if place in places[:i]:
      raise MyoDexError(
        f"checkpoints {checkpoints[places.index(place)]} and {checkpoints[i]} would write the same eval documents "
        f"({place[0]}, label {place[1]!r}); give checkpoints of different iterations, or evaluate them in separate calls"
      )
  env = MyoDexEnv(env_cfg)
  results = []
  runs: dict[tuple[Path, float], list[tuple[Path, dict]]] = {}
  for checkpoint, data, run_kind, (where, name) in zip(checkpoints, loaded, kinds, places):
    actor = load_policy(data, env, str(checkpoint))
    where.mkdir(parents=True, exist_ok=True)
    docs = {}
    for level in noise_mm:
      # The environment reads the noise level at every observation, so one environment serves every level.
      env.cfg.observations.noise_mm = float(level)
      doc = eval_document(str(checkpoint), data["infos"], run_kind, name, episodes, level, env_cfg, run_episodes(env, actor))
      # The backends warn of buffers that overflowed during the level's episodes, whose metrics are then wrong.
      env.physics.overflow()
      # Written at once, so that an evaluation cut short keeps the checkpoints it scored.
      path = where / f"{re.sub(r'[^A-Za-z0-9._-]+', '_', name)}_noise{level:g}mm.json"
      atomic_write_text(path, json.dumps(doc, indent=2))
      runs.setdefault((checkpoint.resolve().parent, float(level)), []).append((path, doc))
      docs[float(level)] = doc
    results.append(CheckpointEval(where, docs))
  # A run's checkpoints scored together give its samples to solve, once all of them are scored.
  for written in runs.values():
    if len(written) > 1:
      mark_first_solved([doc for _, doc in written])
      for path, doc in written:
        atomic_write_text(path, json.dumps(doc, indent=2))
  return results


def mark_first_solved(docs: Sequence[dict]) -> None:
  """Sets `samples_to_solve` and `iterations_to_solve` of every task in the eval documents of one run's
  checkpoints at one noise level: the samples and iterations of the earliest of those checkpoints that solved
  the task (S >= 0.8), in its document and every later one; null before it, and in all where none solved it.

  So the samples to solve are measured by the deterministic policy, at the spacing of the checkpoints scored:
  an upper bound by at most that spacing.
  """
  ordered = sorted(docs, key=lambda doc: doc["samples"])
  for task in ordered[0]["tasks"]:
    first = None
    for doc in ordered:
      entry = doc["tasks"][task]
      if first is None and entry["solved"]:
        first = doc
      entry["samples_to_solve"] = None if first is None else first["samples"]
      entry["iterations_to_solve"] = None if first is None else first["iterations"]


def noise_levels(values: list[str]) -> tuple[float, ...]:
  """Noise levels in mm from the command line: separate values, comma-separated lists, or both."""
  parts = [part for value in values for part in value.split(",") if part.strip()]
  try:
    return tuple(float(part) for part in parts)
  except ValueError:
    raise ValueError(f"noise levels must be numbers in mm, e.g. 0,10,20,50,100; got {' '.join(values)!r}") from None


# tyro takes `--noise-mm 0 10 20` for a tuple; this also accepts the spec's `--noise-mm 0,10,20`.
NOISE_LEVELS = tyro.constructors.PrimitiveConstructorSpec(
  nargs="*",
  metavar="MM[,MM...]",
  instance_from_str=noise_levels,
  is_instance=lambda value: isinstance(value, tuple),
  str_from_instance=lambda levels: [",".join(f"{level:g}" for level in levels)],
)


@dataclass
class EvalArgs:
  """Evaluate a checkpoint's deterministic policy: success, error, orientation and solved per task."""

  checkpoint: tuple[str, ...]
  """One checkpoint, or several of one environment (e.g. a run's `model_*.pt`), each scored in
  `iter<N>/` under its eval directory."""
  tasks: tuple[str, ...] = ()
  """Tasks or splits (default: the tasks the checkpoint was trained on)."""
  episodes: int = 10
  noise_mm: Annotated[tuple[float, ...], NOISE_LEVELS] = (0.0,)
  """Observation noise levels on the object position (mm), e.g. 0,10,20,50,100; one evaluation each."""
  device: str = "cpu"
  kind: str = ""
  label: str = ""
  json: str = ""
  """Directory that receives one eval JSON file per noise level, and `noise.png` for several levels (default:
  `eval/` beside the checkpoint, where `myodex report --runs` and `myodex study` find it)."""
  targets: str = ""
  """`reachable` or `myosuite` (default: the checkpoint's; another setting warns)."""
  nthread: int | None = None
  """Threads of the MuJoCo C backend (default: the checkpoint's training setting, every core unless it set fewer);
  fewer leave cores to a training beside it."""
