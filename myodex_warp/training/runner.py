"""The training core shared by every script: MyoDexEnv → RslRlVecEnv → rsl-rl's OnPolicyRunner, one iteration at a time.

A run directory `<log_root>/<run_name>/` holds:

- `config.json`: the resolved TrainCfg (`dataclasses.asdict`);
- `versions.json`: python, torch, mujoco, mujoco_warp, warp and rsl_rl versions, the git revision (`dirty`
  when the work tree has changes; "unknown" outside git) and the `hardware` (the GPU's name, or the CPU's model
  and cores) of the process that started the run, and under `resumes` those of each process that resumed it,
  with the `iteration` it resumed at;
- TensorBoard event files, with the physics' buffer counts of `buffers` below (`Physics/ncon_max`,
  `Physics/nefc_max`, `Physics/ncollision_max`, and `Physics/<group>/nefc_max` and so on for worlds stepped in
  groups);
- `metrics.jsonl`: one line per iteration with the keys `iteration` (iterations done), `samples` (environment
  samples done, by all processes), `wall_time` (s of training, summed over resumed processes), `samples_per_s`,
  `processes` (how many trained together, torchrun's WORLD_SIZE), `collect_s` and
  `update_s` (the iteration's seconds of collection, returns included, and of the PPO update), `mean_reward`
  (mean return of the episodes finished in the iteration; null if none), `step_reward` (mean reward per step),
  `episodes`, `mean_success`, `mean_error`, `mean_length` (means over the tasks with a finished episode of
  success, position error over the steps the episode lasted, and those steps; null if none), `mean_lifted` (the
  share of episodes whose object rose to the lift-bonus height, `myodex_warp.mdp.metrics`). A longer episode
  averages its error over more steps, so E can rise while a policy improves: judge by S,
  `overflowed` (whether a physics buffer overflowed during the iteration: its physics is wrong, and the backend
  also warned), `buffers` (the most contacts, constraint rows of one world and broadphase pairs any physics
  step of the iteration needed, `Overflow.counts()`: size the buffers from these, docs/reliability.md) and
  `tasks` ({task: {"success", "error", "length", "lifted"}});
- checkpoints `model_<iterations>.pt` every `save_interval` iterations and at the end, and `latest.pt`; each is
  written atomically, so a write cut short never replaces the last complete one;
- `curve.png`: success against samples (the paper's Fig. 7), written at the end;
- `.lock`: held (flock) by the process training in the directory, so a second process given the same run name,
  or resuming a run that is still going, is refused instead of interleaving its writes.

A checkpoint is rsl-rl's format (`actor_state_dict`, `critic_state_dict`, `optimizer_state_dict`, `iter`) with
`infos` = {"iteration", "samples", "wall_time", "kind", "tasks", "obs_dims", "num_actions", "actor_cfg",
"obs_groups", "env"}: enough to resume the run and to rebuild the actor for evaluation.

Under torchrun (`torchrun --nproc-per-node N train/multitask.py ...`, myodex_warp/distributed.py) every process
steps `env.num_envs` worlds of its own, seeded `seed + rank`, and rsl-rl's PPO averages the gradients and
syncs the observation normalisers over the processes; the policy starts from process 0's weights. Process 0
alone writes the run directory, and what it records covers every process: `samples` counts all their samples,
the returns, `step_reward` and the task metrics are over all their worlds, `buffers` are the most any process
needed and `overflowed` whether any overflowed; `processes` in metrics.jsonl says how many there were. A resume
loads the same checkpoint in every process, and may use another number of processes than the run before it.
"""

from __future__ import annotations

import dataclasses
import fcntl
import itertools
import json
import math
import os
import pickle
import platform
import subprocess
import time
import warnings
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager, nullcontext
from dataclasses import dataclass
from importlib import metadata
from pathlib import Path
from typing import IO

import torch
from matplotlib.figure import Figure
from rsl_rl.models import MLPModel
from rsl_rl.runners import OnPolicyRunner
from rsl_rl.utils import resolve_class
from tensordict import TensorDict
from torch.utils.tensorboard import SummaryWriter

from myodex_warp.distributed import Processes
from myodex_warp.envs.config import EnvCfg, env_cfg
from myodex_warp.envs.myodex_env import MyoDexEnv
from myodex_warp.envs.rsl_rl import RslRlVecEnv
from myodex_warp.errors import MyoDexError
from myodex_warp.figures import save_figure
from myodex_warp.files import atomic_write, atomic_write_text
from myodex_warp.sim.grasp_buffers import short_buffers
from myodex_warp.training import config as cfg_lib
from myodex_warp.training.config import TrainCfg
from myodex_warp.training.precision import update_precision

LATEST = "latest.pt"
METRICS = "metrics.jsonl"
_PACKAGES = {"torch": "torch", "mujoco": "mujoco", "mujoco_warp": "mujoco-warp", "warp": "warp-lang", "rsl_rl": "rsl-rl-lib"}


@dataclass
class Progress:
  """Counters of a run, stored in every checkpoint so that a resumed run continues them."""

  iteration: int = 0
  samples: int = 0
  wall_time: float = 0.0


@dataclass
class RunResult:
  run_dir: Path
  checkpoint: Path
  progress: Progress
  processes: Processes = Processes()
  """The process that returns it among those that trained (torchrun); only process 0 wrote `run_dir`."""


# Files --------------------------------------------------------------------------------------------------------


def atomic_save(obj: object, path: str | Path) -> Path:
  """`torch.save` to `path` atomically: it holds the previous complete checkpoint or the new one."""
  return atomic_write(path, lambda f: torch.save(obj, f))


def append_jsonl(path: Path, record: dict) -> None:
  """Appends one JSON line and forces it to disk, so a killed run keeps every completed iteration."""
  with open(path, "a") as f:
    f.write(json.dumps(record) + "\n")
    f.flush()
    os.fsync(f.fileno())


def read_jsonl(path: str | Path) -> list[dict]:
  path = Path(path)
  if not path.exists():
    return []
  return [json.loads(line) for line in path.read_text().splitlines() if line.strip()]


def hardware(device: str) -> str:
  """What a process computing on `device` runs on: the GPU's name for a CUDA device (every GPU figure names
  its card), else the CPU's model and its number of cores."""
  if device.startswith("cuda") and torch.cuda.is_available():
    return torch.cuda.get_device_name(torch.device(device))
  model = platform.processor() or platform.machine()
  try:
    names = [line.split(":", 1)[1].strip() for line in Path("/proc/cpuinfo").read_text().splitlines() if line.startswith("model name")]
    model = names[0] if names else model
  except OSError:
    pass
  return f"{model}, {os.cpu_count()} cores"


def versions(device: str | None = None) -> dict[str, str]:
  """Versions of the stack and the git revision of this checkout; with `device`, also the `hardware` it runs on."""
  out = {"python": platform.python_version()}
  if device is not None:
    out["hardware"] = hardware(device)
  for name, dist in _PACKAGES.items():
    try:
      out[name] = metadata.version(dist)
    except metadata.PackageNotFoundError:
      out[name] = "not installed"
  root = Path(__file__).resolve().parents[2]
  try:
    rev = subprocess.run(["git", "rev-parse", "HEAD"], cwd=root, capture_output=True, text=True, check=True).stdout.strip()
    status = subprocess.run(["git", "status", "--porcelain"], cwd=root, capture_output=True, text=True, check=True).stdout
    out["git"] = rev + ("-dirty" if status.strip() else "")
  except (OSError, subprocess.CalledProcessError):
    out["git"] = "unknown"
  return out


def from_dict(cls: type, data: dict):
  """Rebuilds a (nested) config dataclass from `dataclasses.asdict` output; JSON lists become tuples."""
  default = cls()
  kwargs = {}
  for f in dataclasses.fields(cls):
    if f.name not in data:
      continue
    value, current = data[f.name], getattr(default, f.name)
    if dataclasses.is_dataclass(current):
      value = from_dict(type(current), value)
    elif isinstance(value, list):
      value = tuple(value)
    kwargs[f.name] = value
  return cls(**kwargs)


# Checkpoints --------------------------------------------------------------------------------------------------


def load_checkpoint(path: str | Path) -> dict:
  """Reads a checkpoint of this project (PPO or student) on the CPU; MyoDexError if it is not one."""
  path = Path(path)
  if not path.is_file():
    raise MyoDexError(f"checkpoint {str(path)!r} does not exist")
  try:
    data = torch.load(path, map_location="cpu", weights_only=False)
  except (RuntimeError, EOFError, ValueError, pickle.UnpicklingError) as error:
    raise MyoDexError(f"checkpoint {str(path)!r} is corrupt or truncated ({type(error).__name__}); give a complete .pt file") from None
  if not isinstance(data, dict) or "actor_state_dict" not in data or not isinstance(data.get("infos"), dict):
    raise MyoDexError(f"{path} is not a myodex_warp checkpoint (expected actor_state_dict and infos)")
  return data


def check_resumable(data: dict, path: str | Path) -> None:
  """Raises MyoDexError when a checkpoint holds no optimizer state (`write_weights`, a student): a resumed
  run's Adam would start afresh, which is a fine-tune, not the run continued."""
  if "optimizer_state_dict" not in data:
    raise MyoDexError(
      f"{path} holds weights only, no optimizer state, so no run resumes from it; start one from it with "
      "train/finetune.py --prior, or train/learners.py --learners <task>=<checkpoint>"
    )


def write_weights(src: str | Path, dest: str | Path) -> Path:
  """Writes `src`'s checkpoint without Adam's state: the actor and critic with their normalisers, `iter` and
  `infos`, all that a fine-tune or a prior learner starts from, in a third of the size. No run resumes from it
  (`check_resumable`)."""
  data = load_checkpoint(src)
  return atomic_save({key: data[key] for key in ("actor_state_dict", "critic_state_dict", "iter", "infos") if key in data}, dest)


def check_sizes(infos: dict, obs_dims: dict[str, int], where: str, num_actions: int) -> None:
  """Raises MyoDexError when a checkpoint's observation or action sizes differ from the environment's."""
  for group, size in infos["obs_dims"].items():
    if obs_dims.get(group) != size:
      raise MyoDexError(
        f"{where}: the checkpoint's {group!r} observation has size {size} but the environment's has {obs_dims.get(group)}; "
        "use the observation settings (env.observations) the checkpoint was trained with"
      )
  if infos["num_actions"] != num_actions:
    raise MyoDexError(f"{where}: the checkpoint has {infos['num_actions']} actions but the environment has {num_actions}")


def build_actor(obs: TensorDict, actor_cfg: dict, obs_groups: dict[str, list[str]], num_actions: int) -> MLPModel:
  """The actor network described by a checkpoint's `actor_cfg` (rsl-rl's `actor` section)."""
  cls, kwargs = resolve_class(actor_cfg)
  return cls(obs, obs_groups, "actor", num_actions, **kwargs)


def checkpoint_infos(cfg: TrainCfg, env: MyoDexEnv, progress: Progress, actor_cfg: dict, obs_groups: dict) -> dict:
  return {
    **dataclasses.asdict(progress),
    "kind": cfg.kind,
    "tasks": list(env.task_names),
    "obs_dims": env.obs_dims,
    "num_actions": env.num_actions,
    "actor_cfg": actor_cfg,
    "obs_groups": obs_groups,
    "env": dataclasses.asdict(cfg.env),
  }


# Runs ---------------------------------------------------------------------------------------------------------


def find_resume(cfg: TrainCfg) -> Path:
  """The checkpoint that `cfg.resume` names: `latest` (the newest run under log_root, or run_name's), a run
  directory (its latest.pt) or a checkpoint file."""
  if cfg.resume == "latest":
    root = Path(cfg.runner.log_root)
    if cfg.runner.run_name:
      candidates = [root / cfg.runner.run_name / LATEST]
    else:
      candidates = sorted(root.glob(f"*/{LATEST}"), key=lambda p: p.stat().st_mtime)
    found = [p for p in candidates if p.is_file()]
    if not found:
      raise MyoDexError(f"resume 'latest': no run with {LATEST} under {str(root)!r}; give a run directory or checkpoint")
    return found[-1]
  path = Path(cfg.resume)
  path = path / LATEST if path.is_dir() else path
  if not path.is_file():
    raise MyoDexError(
      f"resume {cfg.resume!r}: no such checkpoint or run directory; accepted: latest, a run directory, a .pt file"
    )
  return path


def _new_run_dir(cfg: TrainCfg) -> Path:
  """The directory of a new run: `run_name`'s, or `<kind>_<time stamp>` made unique with a suffix.

  Runs started in the same second get the same time stamp; `mkdir` without `exist_ok` succeeds for exactly one
  process, so each of them takes the first name that no other has.
  """
  root = Path(cfg.runner.log_root)
  if cfg.runner.run_name:
    run_dir = root / cfg.runner.run_name
    if (run_dir / LATEST).exists():
      raise MyoDexError(f"run directory {str(run_dir)!r} already holds a run; pass --resume {run_dir} or another --runner.run-name")
    run_dir.mkdir(parents=True, exist_ok=True)
    return run_dir
  root.mkdir(parents=True, exist_ok=True)
  stamp = f"{cfg.kind}_{time.strftime('%Y%m%d_%H%M%S')}"
  for suffix in itertools.count():
    run_dir = root / (stamp if suffix == 0 else f"{stamp}_{suffix}")
    try:
      run_dir.mkdir()
      return run_dir
    except FileExistsError:
      continue


def _claim(run_dir: Path) -> IO[str]:
  """Locks `run_dir` for this process until the returned file is closed (or the process ends, however).

  Two processes given the same run name, or a resume of a run that is still going, would otherwise append
  to one metrics.jsonl and overwrite each other's checkpoints.
  """
  lock = open(run_dir / ".lock", "w")
  try:
    fcntl.flock(lock, fcntl.LOCK_EX | fcntl.LOCK_NB)
  except BlockingIOError:
    lock.close()
    raise MyoDexError(f"run directory {str(run_dir)!r} is in use by another training process; wait for it or give another --runner.run-name") from None
  return lock


def _resumed_cfg(cfg: TrainCfg, run_dir: Path) -> TrainCfg:
  """The stopped run's own config, with this call's budget and device, so a run can be extended."""
  saved = from_dict(TrainCfg, json.loads((run_dir / "config.json").read_text()))
  saved.runner.max_iterations, saved.runner.max_samples = cfg.runner.max_iterations, cfg.runner.max_samples
  saved.device = cfg.device if cfg.device is not None else saved.env.device
  saved.resume = cfg.resume
  return cfg_lib.resolved(saved)


def _record_resume(run_dir: Path, iteration: int, device: str) -> None:
  # A resumed process may run other code or packages than the one that started the run; each one is kept.
  path = run_dir / "versions.json"
  recorded = json.loads(path.read_text()) if path.is_file() else {}
  recorded.setdefault("resumes", []).append({"iteration": iteration, **versions(device)})
  atomic_write_text(path, json.dumps(recorded, indent=2))


def _truncate_metrics(path: Path, iteration: int) -> None:
  # Lines written after the checkpoint belong to iterations that the resumed run repeats.
  records = read_jsonl(path)
  kept = [r for r in records if r["iteration"] <= iteration]
  if len(kept) != len(records):
    atomic_write_text(path, "".join(json.dumps(r) + "\n" for r in kept))


class EpisodeReturns:
  """Sums rewards per world and the returns of the episodes that finish, on the device: no step synchronises."""

  def __init__(self, num_envs: int, device: torch.device | str):
    self.current = torch.zeros(num_envs, device=device)
    self.total = torch.zeros((), device=device)
    self.count = torch.zeros((), device=device)

  def add(self, rewards: torch.Tensor, dones: torch.Tensor) -> None:
    self.current += rewards
    done = dones.to(self.current.dtype)
    self.total += (self.current * done).sum()
    self.count += done.sum()
    self.current *= 1.0 - done

  def pop(self, processes: Processes = Processes()) -> tuple[float | None, int]:
    """The mean return and the number of the episodes finished since the last pop, over all `processes`."""
    total, count = processes.sum(torch.stack((self.total, self.count))).tolist()
    self.total.zero_()
    self.count.zero_()
    return (total / count if count else None), int(count)


def _has_nan(obs: TensorDict, rewards: torch.Tensor) -> torch.Tensor:
  """A device bool: whether any observation group or reward holds NaN."""
  return torch.stack([torch.isnan(t).any() for t in obs.values()] + [torch.isnan(rewards).any()]).any()


def _metrics_record(
  progress: Progress, dt: float, n: int, returns: tuple[float | None, int], step_reward: float, task_metrics: dict, processes: int
) -> dict:
  keys = ("success", "error", "length", "lifted")
  tasks = {name: {k: row[k] for k in keys} for name, row in task_metrics.items()}
  mean = lambda key: sum(t[key] for t in tasks.values()) / len(tasks) if tasks else None  # noqa: E731
  return {
    "iteration": progress.iteration,
    "samples": progress.samples,
    "wall_time": round(progress.wall_time, 3),
    "samples_per_s": round(n / dt, 1),
    "processes": processes,
    "mean_reward": returns[0],
    "step_reward": step_reward,
    "episodes": returns[1],
    "mean_success": mean("success"),
    "mean_error": mean("error"),
    "mean_length": mean("length"),
    "mean_lifted": mean("lifted"),
    "tasks": tasks,
  }


def _progress_line(record: dict, total: int) -> str:
  fmt = lambda v, spec: "—" if v is None else format(v, spec)  # noqa: E731
  return (
    f"it {record['iteration']}/{total}  samples {record['samples']}  success {fmt(record['mean_success'], '.3f')}  "
    f"error {fmt(record['mean_error'], '.3f')} m over {fmt(record['mean_length'], '.1f')} steps  "
    f"lifted {fmt(record['mean_lifted'], '.2f')}  return {fmt(record['mean_reward'], '.2f')}  {record['samples_per_s']:.0f} samples/s  t {record['wall_time']:.0f}s"
    # Python shows a warning once per place in the code, so an overflow after the first is marked here.
    + ("  physics buffers overflowed" if record["overflowed"] else "")
  )


def plot_curve(run_dir: str | Path) -> Path:
  """Writes `curve.png`: mean and per-task success against environment samples, from metrics.jsonl."""
  run_dir = Path(run_dir)
  records = [r for r in read_jsonl(run_dir / METRICS) if r["mean_success"] is not None]
  fig = Figure(figsize=(6, 4), layout="constrained")
  ax = fig.subplots()
  tasks = sorted({t for r in records for t in r["tasks"]})
  for task in tasks:
    points = [(r["samples"], r["tasks"][task]["success"]) for r in records if task in r["tasks"]]
    ax.plot(*zip(*points), lw=0.6, alpha=0.4)
  if records:
    ax.plot([r["samples"] for r in records], [r["mean_success"] for r in records], color="black", lw=2, label="mean over tasks")
    ax.legend(loc="upper left")
  ax.set_xlabel("environment samples")
  ax.set_ylabel("success")
  ax.set_ylim(0, 1.05)
  ax.set_title(f"{run_dir.name}: {len(tasks)} tasks")
  return save_figure(fig, run_dir / "curve.png")


Prior = Callable[[OnPolicyRunner, MyoDexEnv], None]


class MyoDexRunner(OnPolicyRunner):
  """rsl-rl's OnPolicyRunner, whose processes (torchrun) may train on the CPU as well as on CUDA."""

  def _configure_multi_gpu(self) -> None:
    # rsl-rl 5.5.1 accepts only cuda:{LOCAL_RANK} and starts NCCL; this process group has gloo for the CPU and
    # NCCL for CUDA (myodex_warp.distributed), and `train` joins it before it builds the runner. rsl-rl's PPO
    # reads `cfg["multi_gpu"]`, and its all-reduces and broadcasts work on either backend.
    processes = Processes.from_env()
    self.gpu_world_size, self.gpu_global_rank, self.gpu_local_rank = processes.world_size, processes.rank, processes.local_rank
    self.is_distributed = processes.several
    self.cfg["multi_gpu"] = None
    if not processes.several:
      return
    own = processes.device(torch.device(self.device).type)
    if self.device != own:
      raise MyoDexError(f"the runner's device {self.device!r}: process {processes.rank} of {processes.world_size} trains on {own}")
    self.cfg["multi_gpu"] = {"global_rank": processes.rank, "local_rank": processes.local_rank, "world_size": processes.world_size}
    processes.start()
    if own.startswith("cuda"):
      # NCCL sets up its communicator on the current device at the first collective of CUDA tensors.
      torch.cuda.set_device(own)


def build(cfg: TrainCfg, processes: Processes = Processes()) -> tuple[MyoDexEnv, RslRlVecEnv, OnPolicyRunner, dict]:
  """The environment, its rsl-rl adapter, the runner and the runner's `train_cfg` for a resolved config; among
  several `processes` this one's share of the worlds, on its own device and seed."""
  env = MyoDexEnv(dataclasses.replace(cfg.env, device=processes.device(cfg.env.device), seed=cfg.env.seed + processes.rank))
  vec_env = RslRlVecEnv(env, log_interval=cfg.runner.num_steps_per_env, processes=processes)
  train_cfg = cfg_lib.rsl_rl_cfg(cfg)
  # rsl-rl's Logger is left without a directory: its learn() would re-create the TensorBoard writer and save
  # non-atomic checkpoints on every call, so `train` writes TensorBoard, metrics and checkpoints itself.
  runner = MyoDexRunner(vec_env, train_cfg, log_dir=None, device=str(env.device))
  return env, vec_env, runner, train_cfg


@dataclass
class Rollout:
  """What one iteration's collection leaves besides the algorithm's storage; the tensors stay on the device."""

  obs: TensorDict
  """The observations after the last step, the first of the next iteration."""
  reward_sum: torch.Tensor
  """Sum over the steps of the mean reward over worlds."""
  nan_seen: torch.Tensor
  """Whether any observation or reward was NaN."""
  log: dict
  """The adapter's last `extras["log"]` (empty if it reported none)."""


def collect(alg, vec_env: RslRlVecEnv, obs: TensorDict, returns: EpisodeReturns, num_steps: int) -> Rollout:
  """Steps every world `num_steps` times under the policy into `alg`'s storage and computes the returns.

  Nothing here waits for the device: the caller reads `nan_seen` once the whole rollout is queued.
  """
  device = alg.device
  reward_sum = torch.zeros((), device=device)
  nan_seen = torch.zeros((), dtype=torch.bool, device=device)
  log: dict = {}
  with torch.inference_mode():
    for _ in range(num_steps):
      actions = alg.act(obs)
      obs, rewards, dones, extras = vec_env.step(actions.to(vec_env.device))
      nan_seen |= _has_nan(obs, rewards)
      obs, rewards, dones = obs.to(device), rewards.to(device), dones.to(device)
      alg.process_env_step(obs, rewards, dones, extras)
      returns.add(rewards, dones)
      reward_sum += rewards.mean()
      log = extras.get("log", log)
    alg.compute_returns(obs)
  return Rollout(obs=obs, reward_sum=reward_sum, nan_seen=nan_seen, log=log)


OnUpdate = Callable[[OnPolicyRunner, Progress], None]


def _open_run(cfg: TrainCfg) -> tuple[TrainCfg, Path, Path | None, IO[str]]:
  """The run's config, its directory (locked), the checkpoint it resumes from, and the lock."""
  resume_from = find_resume(cfg) if cfg.resume else None
  if resume_from is not None:
    run_dir = resume_from.parent
    lock = _claim(run_dir)
    return _resumed_cfg(cfg, run_dir), run_dir, resume_from, lock
  run_dir = _new_run_dir(cfg)
  lock = _claim(run_dir)
  atomic_write_text(run_dir / "config.json", json.dumps(dataclasses.asdict(cfg), indent=2))
  atomic_write_text(run_dir / "versions.json", json.dumps(versions(cfg.env.device), indent=2))
  return cfg, run_dir, None, lock


def _share_run(cfg: TrainCfg, processes: Processes) -> tuple[TrainCfg, Path, Path | None, IO[str] | None]:
  """`_open_run` in process 0, whose config, directory and checkpoint every process gets (the lock stays with
  process 0); a MyoDexError there is raised in every process, so that none waits for the others."""
  lock, opened = None, None
  if processes.main:
    try:
      cfg, run_dir, resume_from, lock = _open_run(cfg)
      opened = (cfg, run_dir, resume_from)
    except MyoDexError as error:
      opened = error
  opened = processes.share(opened)
  if isinstance(opened, MyoDexError):
    raise opened
  return (*opened, lock)


def _most_over(processes: Processes, counts: dict) -> dict:
  """`counts` (nested dicts of numbers and flags, the same keys in every process) with each value the most
  any process had: buffer counts are maxima, and an overflow anywhere is one."""
  if not processes.several:
    return counts
  leaves = []

  def collect_leaves(tree: dict) -> None:
    for key, value in tree.items():
      if isinstance(value, dict):
        collect_leaves(value)
      else:
        leaves.append((tree, key))

  collect_leaves(counts)
  # Host values go through gloo, which holds CPU tensors also when the run is on CUDA.
  most = processes.max(torch.tensor([float(tree[key]) for tree, key in leaves], dtype=torch.float64))
  for (tree, key), value in zip(leaves, most.tolist()):
    tree[key] = type(tree[key])(value)
  return counts


@contextmanager
def critic_only(alg, learning_rate: float | None = None) -> Iterator[None]:
  """The block's PPO updates of `alg` train the critic alone, at `learning_rate` where given.

  The actor's parameters take no gradient, so Adam leaves them and their moments as they are; the adaptive
  schedule is held, since it would read the drift of the actor's observation normaliser during the rollout as a
  small KL and raise the rate for nothing. The rate the block found is restored after it, so that the actor's
  first updates take that one, whatever rate the critic learned at.
  """
  params, schedule, rate = list(alg.actor.parameters()), alg.schedule, alg.learning_rate
  for param in params:
    param.requires_grad_(False)
  alg.schedule = "fixed"
  _set_learning_rate(alg, rate if learning_rate is None else learning_rate)
  try:
    yield
  finally:
    for param in params:
      param.requires_grad_(True)
    alg.schedule = schedule
    _set_learning_rate(alg, rate)


def _set_learning_rate(alg, rate: float) -> None:
  # rsl-rl's PPO keeps the rate twice: the schedule's value and the optimizer's, which a fixed schedule steps with.
  alg.learning_rate = rate
  for group in alg.optimizer.param_groups:
    group["lr"] = rate


def checkpoint_due(iteration: int, samples: int, per_iteration: int, save_interval: int, total: int, budgets: Sequence[int] = ()) -> bool:
  """Whether iteration `iteration`, after which the run has `samples`, writes `model_<iteration>.pt`: every
  `save_interval` iterations, the last one, and the first at or past each of the sample `budgets`, so that
  `myodex eval` can score the policy at them."""
  crossed = any(samples - per_iteration < budget <= samples for budget in budgets)
  return iteration % save_interval == 0 or iteration == total or crossed


def train(cfg: TrainCfg, prior: Prior | None = None, on_update: OnUpdate | None = None, budgets: Sequence[int] = ()) -> RunResult:
  """Runs (or resumes) PPO as configured; returns the run directory, the final checkpoint and the counters.

  A checkpoint is written at every `runner.save_interval` iterations, at the end and at each of the sample
  `budgets` (`checkpoint_due`). `prior(runner, env)` is called on a fresh run before the first iteration
  (fine-tuning loads weights there).
  `on_update(runner, progress)` is called in every process after each iteration's update; the tests check with
  it that the processes of a torchrun hold the same weights. The updates of the run's first `ppo.critic_warmup`
  iterations train the critic alone (`critic_only`); a resumed run counts them from its iteration 0.
  """
  processes = Processes.from_env()
  cfg = cfg_lib.resolved(cfg)
  processes.device(cfg.env.device)
  processes.start()
  cfg, run_dir, resume_from, lock = _share_run(cfg, processes)
  # Each process its own exploration noise, as it has its own worlds; the weights are process 0's (below).
  torch.manual_seed(cfg.seed + processes.rank)
  env, vec_env, runner, train_cfg = build(cfg, processes)
  # MuJoCo Warp's buffers are fixed when the env is built, and a policy overflows them only once it has learned
  # the grasps, late in a run; MuJoCo C sizes its arena as it goes. Every process has the same tasks' worlds.
  if env.backend == "warp" and processes.main:
    for message in short_buffers(env.scenes, env.world_task_np, cfg.env.physics):
      warnings.warn(message, stacklevel=2)
  progress = Progress()
  if resume_from is not None:
    data = load_checkpoint(resume_from)
    check_resumable(data, resume_from)
    check_sizes(data["infos"], env.obs_dims, str(resume_from), env.num_actions)
    runner.load(str(resume_from), map_location=str(env.device))
    progress = Progress(**{k: data["infos"][k] for k in ("iteration", "samples", "wall_time")})
    if processes.main:
      _truncate_metrics(run_dir / METRICS, progress.iteration)
      _record_resume(run_dir, progress.iteration, cfg.env.device)
      print(f"resuming {run_dir} at iteration {progress.iteration}, {progress.samples} samples")
  elif prior is not None:
    prior(runner, env)
  alg = runner.alg
  if cfg.ppo.freeze_actor_normalizer:
    # rsl-rl's normaliser stops learning once it has counted `until` samples; from here it has.
    alg.actor.obs_normalizer.until = int(alg.actor.obs_normalizer.count)
  if processes.several:
    # As rsl-rl's learn() does: every process starts from process 0's weights and normalisers, which a resume
    # or a prior loaded alike in all of them, and a fresh run initialised under process 0's seed.
    alg.broadcast_parameters()
  total = cfg_lib.total_iterations(cfg, processes.world_size)
  n = cfg_lib.samples_per_iteration(cfg, processes.world_size)
  infos = lambda: checkpoint_infos(cfg, env, progress, train_cfg["actor"], train_cfg["obs_groups"])  # noqa: E731
  writer = SummaryWriter(log_dir=str(run_dir), purge_step=progress.iteration + 1) if processes.main else None
  alg.train_mode()
  obs = vec_env.get_observations().to(runner.device)
  returns = EpisodeReturns(env.num_envs, runner.device)
  checkpoint = resume_from or run_dir / LATEST
  if processes.main:
    worlds = f"{processes.world_size} processes × {env.num_envs}" if processes.several else str(env.num_envs)
    print(
      f"run {run_dir}: {worlds} worlds × {cfg.runner.num_steps_per_env} steps = {n} samples/iteration, "
      f"{total} iterations, {len(env.task_names)} tasks"
    )
  while progress.iteration < total:
    start = time.time()
    rollout = collect(alg, vec_env, obs, returns, cfg.runner.num_steps_per_env)
    obs = rollout.obs
    # Checked once per iteration rather than per step, so collection never waits on the device; the env
    # already replaces non-finite worlds, so this guards the terms themselves. Summed over the processes, so
    # that all of them stop, none left waiting in the update's all-reduce.
    reward_sum, nan_seen = processes.sum(torch.stack((rollout.reward_sum, rollout.nan_seen.to(rollout.reward_sum.dtype)))).tolist()
    if nan_seen:
      raise MyoDexError(f"the environment returned NaN observations or rewards in iteration {progress.iteration + 1}")
    collect_s = time.time() - start
    warming = critic_only(alg, cfg.ppo.critic_warmup_learning_rate) if progress.iteration < cfg.ppo.critic_warmup else nullcontext()
    with update_precision(alg, cfg.ppo.update_precision), warming:
      losses = alg.update()
      # The rate the update stepped at: during a warm-up the critic's own, which the block gives back at its end.
      learning_rate = alg.learning_rate
    # Once per iteration, as it synchronises with the device; the backends warn about buffers that overflowed.
    report = env.physics.overflow()
    overflow = _most_over(processes, {"overflowed": report.overflowed, **report.counts()})
    dt = time.time() - start
    progress.iteration += 1
    progress.samples += n
    progress.wall_time += dt
    if on_update is not None:
      on_update(runner, progress)
    step_reward = reward_sum / (cfg.runner.num_steps_per_env * processes.world_size)
    record = _metrics_record(progress, dt, n, returns.pop(processes), step_reward, vec_env.last_metrics, processes.world_size)
    record.update(collect_s=round(collect_s, 3), update_s=round(dt - collect_s, 3), overflowed=overflow.pop("overflowed"), buffers=overflow)
    if processes.main:
      append_jsonl(run_dir / METRICS, record)
      _log_tensorboard(writer, progress.iteration, record, losses, learning_rate, alg, rollout.log)
      for name, value in _buffer_scalars(record["buffers"]):
        writer.add_scalar(name, value, progress.iteration)
      print(_progress_line(record, total), flush=True)
    if checkpoint_due(progress.iteration, progress.samples, n, cfg.runner.save_interval, total, budgets):
      checkpoint = run_dir / f"model_{progress.iteration}.pt"
      if processes.main:
        save(runner, run_dir, progress.iteration, infos())
  if processes.main:
    writer.close()
    plot_curve(run_dir)
    lock.close()
  return RunResult(run_dir=run_dir, checkpoint=checkpoint, progress=progress, processes=processes)


def _buffer_scalars(counts: dict, prefix: str = "Physics") -> list[tuple[str, int]]:
  """TensorBoard tags and values of `Overflow.counts()`: `Physics/nefc_max`, a group's `Physics/<group>/nefc_max`."""
  out = [(f"{prefix}/{key}", value) for key, value in counts.items() if key not in ("groups", "overflowed")]
  for name, group in counts.get("groups", {}).items():
    out += _buffer_scalars(group, f"{prefix}/{name}")
  return out


def save(runner: OnPolicyRunner, run_dir: Path, iteration: int, infos: dict) -> Path:
  """Writes `model_<iteration>.pt` and `latest.pt` atomically in rsl-rl's checkpoint format."""
  data = {**runner.alg.save(), "iter": iteration, "infos": infos}
  path = atomic_save(data, run_dir / f"model_{iteration}.pt")
  atomic_save(data, run_dir / LATEST)
  return path


def _log_tensorboard(writer: SummaryWriter, it: int, record: dict, losses: dict, learning_rate: float, alg, env_log: dict) -> None:
  for key, value in losses.items():
    writer.add_scalar(f"Loss/{key}", value, it)
  writer.add_scalar("Loss/learning_rate", learning_rate, it)
  writer.add_scalar("Policy/mean_std", float(alg.get_policy().output_std.detach().mean()), it)
  writer.add_scalar("Perf/samples_per_s", record["samples_per_s"], it)
  writer.add_scalar("Perf/collect_s", record["collect_s"], it)
  writer.add_scalar("Perf/update_s", record["update_s"], it)
  writer.add_scalar("Perf/samples", record["samples"], it)
  writer.add_scalar("Train/step_reward", record["step_reward"], it)
  for key in ("mean_reward", "mean_success", "mean_error", "mean_length", "mean_lifted"):
    if record[key] is not None and math.isfinite(record[key]):
      writer.add_scalar(f"Train/{key}", record[key], it)
      writer.add_scalar(f"Train/{key}_vs_samples", record[key], record["samples"])
  for key, value in env_log.items():
    writer.add_scalar(key.lstrip("/"), float(value), it)


def checkpoint_targets(infos: dict) -> str:
  """The targets a checkpoint was trained on; checkpoints from before `EnvCfg.targets` used MyoSuite's."""
  return infos["env"].get("targets", "myosuite")


def warn_other_targets(infos: dict, targets: str, where: str) -> str:
  """The checkpoint's targets; warns when `targets` (non-empty) differs, since the policy then tracks positions
  it was not trained to reach."""
  trained = checkpoint_targets(infos)
  if targets and targets != trained:
    warnings.warn(f"{where} was trained with targets={trained!r} and runs here with targets={targets!r}", stacklevel=3)
  return trained


def env_cfg_from_infos(infos: dict, targets: str = "", **overrides) -> EnvCfg:
  """The environment a checkpoint was trained in, to run its policy, with `overrides` of top-level fields.

  Start and end are the task's, whatever training used: every episode starts at the pre-grasp, whatever share
  of training's started at reference frames, and ends early by the task family's own test (MyoSuite's 0.25 m
  object and hand tests for MyoDM, TCDM's for the Adroit), whatever `terminations` training had. Training's
  options then change what a policy learns, never what its evaluation measures, and the success of two recipes
  compares one to one.

  `targets` empty keeps the checkpoint's targets; another setting than the checkpoint's warns, since the policy
  then tracks positions it was not trained to reach. The action mapping is always the checkpoint's.
  """
  trained = warn_other_targets(infos, targets, "the checkpoint")
  cfg = from_dict(EnvCfg, infos["env"])
  task_definition = {"reference_starts": 0.0, "terminations": env_cfg(tasks=cfg.tasks).terminations}
  return dataclasses.replace(cfg, targets=targets or trained, **{**task_definition, **overrides})
