"""`myodex peer-check`: MyoSuite 2.12.2's own `TrackEnv` (under MuJoCo 3.6) against `MyoDexEnv`, step by step.

For every task and seed, both start from the task's pre-grasp and take the same actions, uniform in [-1, 1]
(`np.random.default_rng(seed)`), for a whole episode. MyoSuite runs in the peer venv (`peer_venv`); the env
runs here with `targets="myosuite"`, MyoSuite's observation terms and the MuJoCo C backend. At the reset and
after every step the check compares

  obs/qpos, obs/qvel, obs/hand_err, obs/placeholder, obs/obj_err, obs/act   the blocks of the 142 values
  hand_obj_dist                              ‖object COM − lunate COM‖ (MyoSuite's base_error)
  rwd/object, rwd/bonus, rwd/penalty, rwd/pose each of MyoSuite's weighted reward terms, against the env's
                                             (object = object_tracking + hand_object_proximity,
                                             bonus = lift_bonus, penalty = termination, pose = hand_pose_tracking)
  rwd/dense                                  the total reward less its two binary terms
  done                                       MyoSuite's done against the env's termination

each as the largest absolute difference over its values, at all states 0..75. MyoSuite's episode goes on past a
termination, so the env runs without one (its thresholds at infinity) and its termination test with MyoSuite's
thresholds and its penalty weight are applied to each state instead.

The tolerance of a continuous quantity at step t is `margin · envelope(t) + floor`: `envelope(t)` is the
largest difference of that quantity seen at steps <= t between plain MuJoCo 3.6 and plain MuJoCo 4.0 on the
same compiled scene, from the same pre-grasp, under the same controls (`--measure-drift` measures it over
tasks and seeds and writes it to `peer_tolerance.json`); the floor covers the float32 of the env's task
terms. A binary quantity (bonus, penalty, done) must agree, except where the state it thresholds is within
its tolerance of the threshold on either side: the two versions disagree there too. Any other difference
beyond tolerance is a mismatch.

A second comparison, `same-version`, removes the version drift: plain MuJoCo 3.6 in the peer venv steps the
project's own compiled scene (`scene_path`) under the same controls, and the env's task terms score its states;
MyoSuite must agree with that to the floor alone, over the whole episode. Measured, MyoSuite's TrackEnv and
plain MuJoCo 3.6 on the project's scene give the same qpos to the last bit, and the env and plain MuJoCo 4.0
agree to 1e-7 (the env's float32 actions), so the first comparison sees the MuJoCo versions plus anything of
the env's own (its action mapping, backend, context), the second the scene, the pre-grasp, the controls, the
observation, the reward terms and the termination, to the floor.

A mismatch in either is printed with the comparison, task, seed, step, quantity and the excess over tolerance,
and the command exits with code 1.
"""

from __future__ import annotations

import dataclasses
import datetime
import json
import math
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import mujoco
import numpy as np
import torch

from myodex_warp.bench import peer_venv
from myodex_warp.envs.config import EnvCfg
from myodex_warp.envs.myodex_env import NU, MyoDexEnv
from myodex_warp.mdp.actions import muscle_actuators
from myodex_warp.errors import MyoDexError, unknown_value
from myodex_warp.files import atomic_write_text
from myodex_warp.mdp import observations as obs_lib
from myodex_warp.mdp.context import StepContext, TaskTable, step_context
from myodex_warp.mdp.rewards import RewardCfg, compute_rewards
from myodex_warp.mdp.terminations import TerminationCfg, object_lost
from myodex_warp.sim.physics import PhysicsCfg
from myodex_warp.sim.scene import TARGETS, TaskScene, load_task, scene_path
from myodex_warp.tasks import registry

PEER_FORMAT = "myodex-peer-check/1"
TOLERANCE_FORMAT = "myodex-peer-tolerance/1"
TOLERANCE_PATH = Path(__file__).with_name("peer_tolerance.json")
TASKS = (
  # pretrain14: a sphere-like body, long thin ones, a hollow one, a box-like toy and a bottle.
  "airplane-fly1",
  "banana-pass1",
  "cup-drink1",
  "hammer-use1",
  "train-play1",
  "waterbottle-shake1",
  # heldout43: a sphere, a cube, a torus of many convex pieces and the scanned bunny.
  "spheremedium-lift",
  "cubesmall-pass1",
  "toruslarge-inspect1",
  "stanfordbunny-inspect1",
)
OBS_BLOCKS = {
  "obs/qpos": slice(0, 35),
  "obs/qvel": slice(35, 70),
  "obs/hand_err": slice(70, 99),
  "obs/placeholder": slice(99, 100),
  "obs/obj_err": slice(100, 103),
  "obs/act": slice(103, 142),
}
CONTINUOUS = (*OBS_BLOCKS, "hand_obj_dist", "rwd/object", "rwd/pose", "rwd/dense")
BINARY = ("rwd/bonus", "rwd/penalty", "done")
QUANTITIES = CONTINUOUS + BINARY
FLOOR = {q: 1e-5 for q in CONTINUOUS} | {"obs/qvel": 1e-4}
"""Absolute floor of each tolerance: the env's task terms are float32 (1e-7 of values up to 10, velocities up to
several hundred rad/s), MyoSuite's float64."""
MYOSUITE_WEIGHTS = {"object": 1.0, "bonus": 1.0, "penalty": -2.0, "pose": 0.0}
"""TrackEnv.DEFAULT_RWD_KEYS_AND_WEIGHTS; the worker reports the weights of the env it ran and the check fails
when they differ from these (MyoSuite itself changed)."""


@dataclass
class PeerCheckArgs:
  """Step MyoSuite 2.12.2's TrackEnv (MuJoCo 3.6, a venv of its own) and MyoDexEnv side by side and compare."""

  tasks: tuple[str, ...] = TASKS
  """Tasks (names, MyoSuite ids or splits)."""
  seeds: tuple[int, ...] = (0, 1, 2)
  """Seeds of the action sequences; one episode of each per task."""
  steps: int = 75
  """Control steps per episode (MyoSuite's 75)."""
  margin: float = 3.0
  """Tolerance = margin x the MuJoCo 3.6-vs-4.0 drift envelope + floor."""
  tolerance: str = str(TOLERANCE_PATH)
  """The drift envelope (written by --measure-drift)."""
  targets: str = "myosuite"
  """The env's targets; `reachable` is a deliberate mismatch, to see the check fail."""
  measure_drift: bool = False
  """Instead of checking: run plain MuJoCo 3.6 and 4.0 on the scenes and write the envelope to --tolerance."""
  out: str | None = None
  """Write the result (JSON) here."""
  cache_dir: str | None = None
  """Asset cache directory, which holds the peer venv too (default: $MYODEX_WARP_CACHE or ~/.cache/myodex-warp)."""


# Traces -----------------------------------------------------------------------------------------------------
# A trace is one episode seen by one side: `obs` (nstep+1, 142), `hand_obj_dist` and `obj_z` (nstep+1,), the
# rewards `rwd/*` and `done` (nstep,); index t of the step arrays is the step into state t+1.


def action_sequence(seed: int, steps: int) -> np.ndarray:
  """(steps, 45) actions uniform in [-1, 1]."""
  return np.random.default_rng(seed).uniform(-1.0, 1.0, (steps, NU))


def _peer_rewards(reward: torch.Tensor, terms: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
  """The env's weighted terms under MyoSuite's names (see the module docstring)."""
  zero = torch.zeros_like(reward)
  out = {
    "rwd/object": terms.get("object_tracking", zero) + terms.get("hand_object_proximity", zero),
    "rwd/bonus": terms.get("lift_bonus", zero),
    "rwd/penalty": terms.get("termination", zero),
    "rwd/pose": terms.get("hand_pose_tracking", zero),
  }
  out["rwd/dense"] = reward - out["rwd/bonus"] - out["rwd/penalty"]
  return out


def _ctx_record(ctx: StepContext, vocab_size: int) -> dict[str, np.ndarray]:
  o = obs_lib.ObsInput(ctx=ctx, obj_pos=ctx.obj_pos, vocab_size=vocab_size)
  return {
    "obs": obs_lib.compute(obs_lib.MYOSUITE_TERMS, o).double().numpy(),
    "hand_obj_dist": ctx.hand_obj_dist.double().numpy(),
    "obj_z": ctx.obj_pos[:, 2].double().numpy(),
  }


def _stack(records: list[dict[str, np.ndarray]], world: int) -> dict[str, np.ndarray]:
  return {k: np.stack([r[k][world] for r in records]) for k in records[0]}


def env_traces(scene_name: str, actions: np.ndarray, targets: str, cache_dir: str | None) -> list[dict[str, np.ndarray]]:
  """MyoDexEnv's traces of one task, one world per action sequence (`actions` (nseq, nstep, 45))."""
  cfg = EnvCfg(
    tasks=(scene_name,),
    num_envs=len(actions),
    episode_length=actions.shape[1],
    targets=targets,
    observations=obs_lib.ObservationCfg(policy=obs_lib.MYOSUITE_TERMS),
    physics=PhysicsCfg(backend="mujoco"),
    # MyoSuite's episode goes on past a termination, the env's would reset: the env runs without one and its
    # termination test is applied to each state with MyoSuite's thresholds below.
    terminations=TerminationCfg(object_fail=math.inf, hand_fail=math.inf),
    cache_dir=cache_dir,
  )
  env = MyoDexEnv(cfg)
  termination_weight = cfg.rewards.weights.get("termination", 0.0)
  states = [_ctx_record(env._reset_ctx, env.vocab_size)]
  steps = []
  for t in range(actions.shape[1]):
    result = env.step(torch.tensor(actions[:, t], dtype=torch.float32))
    states.append(_ctx_record(result.ctx, env.vocab_size))
    done = object_lost(TerminationCfg(), result.ctx)
    penalty = termination_weight * done.float()
    rewards = _peer_rewards(result.reward + penalty, result.terms | {"termination": penalty})
    steps.append({k: v.double().numpy() for k, v in rewards.items()} | {"done": done.numpy()})
  return [_stack(states, w) | _stack(steps, w) for w in range(len(actions))]


def myosuite_traces(python: Path, task: registry.TaskSpec, actions: np.ndarray) -> list[dict[str, np.ndarray]]:
  """MyoSuite TrackEnv's traces of one task (run by the worker in the peer venv)."""
  # The object by name: MyoSuite registers MyoHandPiggybankPass-v0 with the wineglass, the task is the
  # piggybank's (tasks/myodm.json); for every other task this is the registration's own object.
  jobs = [{"id": f"s{i}", "env_id": task.id, "kwargs": {"object_name": task.object}} for i in range(len(actions))]
  out = peer_venv.run_worker(python, "myosuite", jobs, {f"s{i}/actions": a for i, a in enumerate(actions)})
  traces = []
  for i in range(len(actions)):
    weights = json.loads(str(out[f"s{i}/weights"]))
    if weights != MYOSUITE_WEIGHTS:
      raise MyoDexError(f"MyoSuite's {task.id} has reward weights {weights}, the check expects {MYOSUITE_WEIGHTS}")
    rwd = {f"rwd/{k}": w * out[f"s{i}/rwd/{k}"] for k, w in weights.items()}
    rwd["rwd/dense"] = out[f"s{i}/rwd/dense"] - rwd["rwd/bonus"] - rwd["rwd/penalty"]
    traces.append(
      {
        "obs": out[f"s{i}/obs"],
        "hand_obj_dist": out[f"s{i}/base_error"],
        "obj_z": out[f"s{i}/obj_com"][:, 2],
        "done": out[f"s{i}/done"],
        **rwd,
      }
    )
  return traces


def controls(model: mujoco.MjModel, actions: np.ndarray) -> np.ndarray:
  """MyoSuite's controls of `actions`: the muscles' sigmoid, the arm's raw value (NumPy, for plain MuJoCo)."""
  a = np.clip(actions, -1.0, 1.0)
  return np.where(muscle_actuators(model), 1.0 / (1.0 + np.exp(-5.0 * (a - 0.5))), a)


def mujoco_states(scene: TaskScene, ctrl: np.ndarray) -> dict[str, np.ndarray]:
  """Plain MuJoCo (this process's version) on the compiled scene: what `peer_worker.run_mujoco` records."""
  model = scene.model
  data = mujoco.MjData(model)
  data.qpos[:] = scene.qpos_init
  mujoco.mj_forward(model, data)
  keys = ("qpos", "qvel", "act", "xipos", "ximat")
  states = {k: [np.array(getattr(data, k))] for k in keys}
  for c in ctrl:
    data.ctrl[:] = c
    mujoco.mj_step(model, data, 10)
    mujoco.mj_forward(model, data)
    for k in keys:
      states[k].append(np.array(getattr(data, k)))
  return {k: np.stack(v) for k, v in states.items()}


def trace_from_states(scene: TaskScene, states: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
  """The compared quantities of a plain MuJoCo trajectory, by the env's own task terms (targets=myosuite)."""
  table = TaskTable.build([scene], (scene.name,), "cpu", "myosuite")
  n = len(states["qpos"])
  ctx = step_context(
    table,
    torch.zeros(n, dtype=torch.long),
    torch.arange(n),
    torch.tensor(states["qpos"]),
    torch.tensor(states["qvel"]),
    torch.tensor(states["act"]),
    torch.tensor(states["xipos"]),
    torch.tensor(states["ximat"]).reshape(n, -1, 3, 3),
    scene.object_body,
    scene.wrist_body,
  )
  terminated = object_lost(TerminationCfg(), ctx)
  reward, terms = compute_rewards(RewardCfg(), ctx, terminated)
  trace = _ctx_record(ctx, 1)
  trace.update({k: v[1:].double().numpy() for k, v in _peer_rewards(reward, terms).items()})
  trace["done"] = terminated[1:].numpy()
  return trace


# Tolerance and comparison -----------------------------------------------------------------------------------


@dataclass
class Tolerance:
  """Per-step tolerance of each continuous quantity: margin · envelope(t) + floor."""

  envelope: dict[str, np.ndarray]
  """(nstep+1,) per quantity, non-decreasing: the largest version drift seen at steps <= t."""
  margin: float = 3.0
  floor: dict[str, float] = field(default_factory=lambda: dict(FLOOR))

  def at(self, quantity: str, t: int) -> float:
    env = self.envelope[quantity]
    return self.margin * float(env[min(t, len(env) - 1)]) + self.floor[quantity]

  @staticmethod
  def load(path: str | Path, margin: float) -> Tolerance:
    if not Path(path).is_file():
      raise MyoDexError(f"tolerance file {path} does not exist; write one with `myodex peer-check --measure-drift --tolerance {path}`")
    raw = json.loads(Path(path).read_text())
    if raw.get("format") != TOLERANCE_FORMAT:
      raise MyoDexError(f"{path} is not a peer tolerance file (format {raw.get('format')!r}, expected {TOLERANCE_FORMAT!r})")
    return Tolerance(envelope={q: np.asarray(raw["envelope"][q]) for q in CONTINUOUS}, margin=margin)


SAME_VERSION = Tolerance(envelope={q: np.zeros(1) for q in CONTINUOUS}, margin=0.0)
"""MyoSuite against the project's scene and task terms under the same MuJoCo 3.6: the floor alone."""


def differences(a: dict[str, np.ndarray], b: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
  """The largest absolute difference of each continuous quantity (nstep+1,) between two traces: observation
  quantities at states 0..nstep, reward quantities at the state they reward (index 0 is 0)."""
  out = {q: np.abs(a["obs"][:, s] - b["obs"][:, s]).max(-1) for q, s in OBS_BLOCKS.items()}
  out["hand_obj_dist"] = np.abs(a["hand_obj_dist"] - b["hand_obj_dist"])
  for q in ("rwd/object", "rwd/pose", "rwd/dense"):
    out[q] = np.concatenate(([0.0], np.abs(a[q] - b[q])))
  return out


def _near_threshold(a: dict, b: dict, quantity: str, t: int, tol: Tolerance, lift_z: float, fail: float) -> bool:
  """Whether the state that binary `quantity` thresholds is, at state t, within tolerance of its threshold on
  either side, so that MuJoCo versions alone could flip it."""
  if quantity == "rwd/bonus":
    return any(abs(x["obj_z"][t] - lift_z) <= tol.at("obs/obj_err", t) for x in (a, b))
  pos_tol = math.sqrt(3.0) * tol.at("obs/obj_err", t)
  return any(
    abs(np.linalg.norm(x["obs"][t, OBS_BLOCKS["obs/obj_err"]]) - fail) <= pos_tol
    or abs(x["hand_obj_dist"][t] - fail) <= tol.at("hand_obj_dist", t)
    for x in (a, b)
  )


@dataclass
class EpisodeResult:
  worst: dict[str, dict]
  """Per continuous quantity: the largest difference, its step, and the largest difference / tolerance; per
  binary one, the steps at which the two differ (at a threshold or not)."""
  mismatches: list[dict]


def compare(
  reference: dict[str, np.ndarray], candidate: dict[str, np.ndarray], tol: Tolerance, lift_z: float, fail: float = 0.25
) -> EpisodeResult:
  """Compares `candidate` (the env) with `reference` (MyoSuite) at every step (see the module docstring)."""
  diff = differences(reference, candidate)
  nstate = len(reference["obs"])
  mismatches, worst = [], {}
  for q in CONTINUOUS:
    d = diff[q]
    limit = np.array([tol.at(q, t) for t in range(nstate)])
    ratio = d / limit
    worst[q] = {
      "max": float(d.max()),
      "step_of_max": int(np.argmax(d)),
      "ratio": float(ratio.max()),
      "step_of_ratio": int(np.argmax(ratio)),
    }
    over = np.flatnonzero(d > limit)
    if len(over):
      t = int(over[0])
      excess = float(d[t] - limit[t])
      mismatches.append({"quantity": q, "step": t, "difference": float(d[t]), "tolerance": float(limit[t]), "excess": excess})
  for q in BINARY:
    differ = [t + 1 for t in range(nstate - 1) if not np.isclose(reference[q][t], candidate[q][t])]
    worst[q] = {"differing_steps": differ}
    away = [t for t in differ if not _near_threshold(reference, candidate, q, t, tol, lift_z, fail)]
    if away:
      t = away[0]
      values = {"myosuite": float(reference[q][t - 1]), "env": float(candidate[q][t - 1])}
      mismatches.append({"quantity": q, "step": t, **values, "excess": "differs away from its threshold"})
  mismatches.sort(key=lambda m: m["step"])
  return EpisodeResult(worst=worst, mismatches=mismatches)


# Drift measurement ------------------------------------------------------------------------------------------


def envelope(diffs: list[dict[str, np.ndarray]]) -> dict[str, np.ndarray]:
  """The non-decreasing envelope (nstep+1,) of each quantity over episodes: the largest difference at steps <= t."""
  return {q: np.maximum.accumulate(np.max([d[q] for d in diffs], axis=0)) for q in CONTINUOUS}


def peer_mujoco_traces(
  python: Path, scene: TaskScene, ctrl: list[np.ndarray], cache_dir: str | None
) -> tuple[list[dict], dict]:
  """Plain MuJoCo 3.6 (the peer venv) on the project's compiled scene of `scene` under each control sequence,
  scored by the env's task terms; and the peer venv's versions."""
  xml = str(scene_path(scene.task.object, cache_dir))
  jobs = [{"id": f"s{i}", "xml": xml} for i in range(len(ctrl))]
  inputs = {f"s{i}/ctrl": c for i, c in enumerate(ctrl)} | {f"s{i}/qpos_init": scene.qpos_init for i in range(len(ctrl))}
  out = peer_venv.run_worker(python, "mujoco", jobs, inputs)
  keys = ("qpos", "qvel", "act", "xipos", "ximat")
  traces = [trace_from_states(scene, {k: out[f"s{i}/{k}"] for k in keys}) for i in range(len(ctrl))]
  return traces, json.loads(str(out["versions"]))


def measure_drift(args: PeerCheckArgs, python: Path, versions: dict) -> dict:
  """Plain MuJoCo 3.6 (the peer venv) against this process's MuJoCo on each task's compiled scene."""
  diffs, episodes = [], []
  for name in registry.resolve(args.tasks):
    scene = load_task(name, args.cache_dir)
    ctrl = [controls(scene.model, action_sequence(s, args.steps)) for s in args.seeds]
    olds, versions["peer"] = peer_mujoco_traces(python, scene, ctrl, args.cache_dir)
    for i, (seed, old) in enumerate(zip(args.seeds, olds)):
      new = trace_from_states(scene, mujoco_states(scene, ctrl[i]))
      d = differences(old, new)
      diffs.append(d)
      done = np.flatnonzero(old["done"])
      flips = {q: [t + 1 for t in np.flatnonzero(old[q] != new[q]).tolist()] for q in BINARY}
      at = {n: {q: float(d[q][n]) for q in CONTINUOUS} for n in (1, 10, 25, 50, args.steps) if n <= args.steps}
      first_done = int(done[0]) + 1 if len(done) else None
      episodes.append({"task": scene.name, "seed": seed, "first_done": first_done, "difference_at": at, "binary_flips": flips})
      qpos = " ".join(f"{d['obs/qpos'][min(n, args.steps)]:.1e}" for n in (1, 10, 75))
      print(f"{scene.name:<24} seed {seed}  done at {first_done}  qpos at 1/10/75: {qpos}  act {d['obs/act'].max():.1e}", flush=True)
  env = envelope(diffs)
  return {
    "format": TOLERANCE_FORMAT,
    "measured": datetime.datetime.now(datetime.UTC).strftime("%Y-%m-%d %H:%M UTC"),
    "command": "python -m myodex_warp peer-check " + " ".join(sys.argv[2:]),
    "what": "per step, the largest |MuJoCo 3.6 - MuJoCo 4.0| of each quantity at steps <= t over the episodes, "
    "plain mj_step on the same compiled scene from the same pre-grasp under the same controls",
    "versions": versions,
    "tasks": sorted({e["task"] for e in episodes}),
    "seeds": list(args.seeds),
    "episodes": episodes,
    "envelope": {q: [float(x) for x in v] for q, v in env.items()},
  }


# The command ------------------------------------------------------------------------------------------------


def _versions() -> dict:
  from importlib import metadata

  project = {"mujoco": mujoco.__version__, "torch": torch.__version__, "myodex-warp": metadata.version("myodex-warp")}
  return {"project": project}


def check(args: PeerCheckArgs, python: Path, tol: Tolerance, versions: dict) -> dict:
  tasks, failures = [], []
  for task in registry.resolve(args.tasks):
    scene = load_task(task, args.cache_dir)
    actions = np.stack([action_sequence(s, args.steps) for s in args.seeds])
    t0 = time.perf_counter()
    peer = myosuite_traces(python, task, actions)
    t1 = time.perf_counter()
    ours = env_traces(task.name, actions, args.targets, args.cache_dir)
    t2 = time.perf_counter()
    plain, versions["peer"] = peer_mujoco_traces(python, scene, [controls(scene.model, a) for a in actions], args.cache_dir)
    t3 = time.perf_counter()
    episodes = []
    for seed, a, b, c in zip(args.seeds, peer, ours, plain):
      r = compare(a, b, tol, scene.lift_z)
      same = compare(a, c, SAME_VERSION, scene.lift_z)
      episodes.append({"seed": seed, **dataclasses.asdict(r), "same_version": dataclasses.asdict(same)})
      failures += [{"task": task.name, "seed": seed, "comparison": "env", **m} for m in r.mismatches]
      failures += [{"task": task.name, "seed": seed, "comparison": "same-version", **m} for m in same.mismatches]
    seconds = {"myosuite": t1 - t0, "env": t2 - t1, "plain_mujoco_3.6": t3 - t2}
    splits = list(registry.splits_of(task))
    tasks.append({"task": task.name, "id": task.id, "object": task.object, "splits": splits, "episodes": episodes, "seconds": seconds})
    _print_task(tasks[-1])
  return {
    "format": PEER_FORMAT,
    "ok": not failures,
    "targets": args.targets,
    "seeds": list(args.seeds),
    "steps": args.steps,
    "margin": args.margin,
    "tolerance": args.tolerance,
    "versions": versions,
    "tasks": tasks,
    "mismatches": failures,
  }


HEADER = f"{'task':<24} {'split':<10} {'qpos':>7} {'qvel':>7} {'obj_err':>7} {'act':>7} {'reward':>7} {'flips':>5} {'3.6':>7}  verdict"


def _print_task(record: dict) -> None:
  """One line per task: the worst difference / tolerance over seeds and steps of the main quantities (1 is the
  tolerance; obj_err includes hand_obj_dist, reward the continuous terms), the steps at which a binary quantity
  differs at its threshold, the worst ratio of the same-version comparison over every quantity (`*` where a
  binary one differed there), and the verdict."""
  eps = record["episodes"]

  def ratio(*qs: str) -> str:
    return f"{max(e['worst'][q]['ratio'] for e in eps for q in qs):7.2f}"

  # The penalty flips with `done`; count each flip of the termination once.
  flips = sum(len(e["worst"][q]["differing_steps"]) for e in eps for q in ("rwd/bonus", "done"))
  same = max(e["same_version"]["worst"][q]["ratio"] for e in eps for q in CONTINUOUS)
  same_flips = sum(len(e["same_version"]["worst"][q]["differing_steps"]) for e in eps for q in BINARY)
  verdict = "ok" if not any(e["mismatches"] or e["same_version"]["mismatches"] for e in eps) else "MISMATCH"
  split = next((s for s in ("pretrain14", "heldout43") if s in record["splits"]), "all90")
  print(
    f"{record['task']:<24} {split:<10} {ratio('obs/qpos')} {ratio('obs/qvel')} {ratio('obs/obj_err', 'hand_obj_dist')} "
    f"{ratio('obs/act')} {ratio('rwd/object', 'rwd/pose', 'rwd/dense')} {flips:>5} {same:7.2f}{'*' if same_flips else ' '} {verdict}",
    flush=True,
  )


def main(args: PeerCheckArgs) -> dict:
  if args.targets not in TARGETS:
    raise unknown_value("targets", args.targets, TARGETS)
  if args.steps < 1 or not args.seeds:
    raise MyoDexError(f"peer-check needs --steps >= 1 and at least one seed, got --steps {args.steps} --seeds {list(args.seeds)}")
  if registry.family_of(registry.resolve(args.tasks)) != "myodm":
    raise MyoDexError(f"peer-check compares the env with MyoSuite's TrackEnv, which runs MyoDM's tasks only, not {list(args.tasks)}")
  python = peer_venv.ensure_venv(args.cache_dir)
  versions = _versions()
  if args.measure_drift:
    result = measure_drift(args, python, versions)
    atomic_write_text(args.tolerance, json.dumps(result, indent=1) + "\n")
    print(f"wrote {args.tolerance}")
    return result
  tol = Tolerance.load(args.tolerance, args.margin)
  print(
    f"MyoSuite 2.12.2 (MuJoCo {peer_venv.PEER_MUJOCO}) against MyoDexEnv (MuJoCo {mujoco.__version__}), "
    f"targets={args.targets}; ratios are difference / tolerance"
  )
  print(HEADER)
  result = check(args, python, tol, versions)
  if args.out:
    atomic_write_text(args.out, json.dumps(result, indent=1) + "\n")
  for m in result["mismatches"][:20]:
    if isinstance(m["excess"], str):
      excess = f"MyoSuite {m['myosuite']:g}, env {m['env']:g}: {m['excess']}"
    else:
      excess = f"{m['difference']:.3g} > tolerance {m['tolerance']:.3g} by {m['excess']:.3g}"
    print(f"mismatch ({m['comparison']}): {m['task']} seed {m['seed']} step {m['step']} {m['quantity']}: {excess}", file=sys.stderr)
  if not result["ok"]:
    raise SystemExit(1)
  print(f"peer check passed: {len(result['tasks'])} tasks x {len(args.seeds)} seeds")
  return result
