"""`myodex bench`: throughput of raw physics, of the environment and of the MuJoCo C baseline, side by side.

Every figure of one run comes from the same machine and the same models, so ratios between rows are
meaningful; absolute numbers name the device they ran on. For each batch size and task set it measures

  env           MyoDexEnv.step control steps/s with random actions, on each requested physics backend
  raw           that backend's physics step alone (10 physics steps per control step; on CUDA the captured
                graph of mujoco_warp.step, which skips the kernels whose work no step uses as the env's does
                unless `--no-skip-unused-kernels`) on the env's own model, over the same trajectory
  terms         the env's own work per step (actions to controls, task terms, resets) with the physics
                call left out, in ms: what separates env from raw
  train         PPO training samples/s, collection and update (`--train-iterations`), with the collection's
                samples/s alone and the update's seconds per iteration
  rollout       MuJoCo C `mujoco.rollout` on all CPU cores, the same scenes and the same control rate
  memory        peak GPU memory per world (CUDA only)

and prints a table and writes JSON. With `--single-tasks` each task of a mixed task set runs as a batch of its
own as well (timed again with doubled buffers if they overflow, up to twice; each row names its `buffers`), and
the mixed batch's speed is given over theirs (`mixed_over_single`). Physics steps/s are
control steps/s times 10. With `--repeats k` the env, raw and rollout timings of a batch alternate k times and
the medians are reported (every sample is in the JSON): on a small CPU machine single timings move by 10-30 %
from run to run.
"""

from __future__ import annotations

import gc
import json
import math
import os
import platform
import re
import time
from dataclasses import asdict, dataclass, replace
from pathlib import Path

import numpy as np
import torch

from myodex_warp.envs.config import env_cfg
from myodex_warp.envs.myodex_env import NU, MyoDexEnv
from myodex_warp.mdp.actions import control_mapping
from myodex_warp.errors import MyoDexError
from myodex_warp.mdp.terminations import TerminationCfg
from myodex_warp.sim.physics import PhysicsCfg, check_ccd_block_dim, check_device
from myodex_warp.tasks import registry


@dataclass
class BenchArgs:
  """Measure physics, environment and baseline throughput."""

  device: str = "cpu"
  sizes: tuple[int, ...] = ()
  """Worlds per batch (default: 8, 32 on cpu; 1024, 4096, 8192, 16384 on cuda)."""
  task_sets: tuple[str, ...] = ("pretrain14", "airplane-fly1")
  """Each entry is one batch: a split or a task list (comma-separated)."""
  backends: tuple[str, ...] = ()
  """Env physics backends to time (default: mujoco and warp on cpu, warp on cuda)."""
  steps: int = 20
  """Timed control steps per measurement (after warm-up)."""
  warmup: int = 3
  rollout_baseline: bool = True
  episode_resets: bool = False
  """Let episodes terminate and reset while timing the env (training-like); off, the worlds run from their
  pre-grasp without resets, the same trajectory shape as the rollout baseline."""
  profile_steps: int = 0
  """On CUDA, env steps to profile per batch with torch.profiler (CUPTI sees every kernel, MuJoCo Warp's
  graph-launched ones too); the table of kernels by GPU time is written beside `out`. 0 skips."""
  train_iterations: int = 0
  """PPO iterations to time per batch (gpu preset, 24 steps per world; the first is warm-up); 0 skips."""
  repeats: int = 1
  """Time env, raw physics and rollout this many times each, alternating; report the medians."""
  rollout_max_worlds: int = 2048
  """Worlds of the rollout baseline at most: its throughput is flat beyond a few hundred worlds, and 16384
  worlds on 16 cores would take half a minute per timing."""
  out: str = "bench.json"
  targets: str = ""
  """`reachable` or `myosuite` for the MyoDM tasks (EnvCfg.targets), `tcdm` for the Adroit tasks; empty: the
  family's default. With `episode_resets` it decides when episodes end."""
  nconmax: int = 160
  njmax: int = 600
  ccd_iterations: int | None = None
  """Override of the models' `opt.ccd_iterations` (35) for env, raw, training and rollout alike."""
  ccd_block_dim: int | None = None
  """Threads per block of MuJoCo Warp's convex-collision kernels for env, raw and training (None: its 64)."""
  multiccd: bool = True
  """Several contacts per touching convex pair (`PhysicsCfg.multiccd`) for env, raw, training and rollout alike."""
  multiccd_objects: tuple[str, ...] = ()
  """With `--no-multiccd`, the objects that keep several contacts per pair (`PhysicsCfg.multiccd_objects`)."""
  multiccd_njmax: int | None = None
  """Constraint rows per world of the worlds with several contacts per pair (`PhysicsCfg.multiccd_njmax`; None: `njmax`)."""
  skip_unused_kernels: bool = True
  """`PhysicsCfg.skip_unused_kernels` for env, raw and training: `--no-skip-unused-kernels` times MuJoCo Warp's
  whole step, the work that no step of MyoHand uses included."""
  concurrent_groups: bool = False
  """`PhysicsCfg.concurrent_groups` for env, raw and training: the groups of a batch that holds
  `multiccd_objects` and other objects step side by side on CUDA streams of their own."""
  world_order: str = "interleaved"
  """The env's `world_order` (interleaved or grouped), for env, raw and training."""
  single_tasks: bool = False
  """Also time each task of every task set that mixes several as a batch of its own, at the same sizes, and
  report each mixed batch's env and raw speed over its tasks' (`mixed_over_single` of the JSON)."""


def timed(fn, calls: int, sync) -> float:
  """Seconds of `calls` calls of `fn`, with `sync` (the device's synchronisation) before and after."""
  sync()
  start = time.perf_counter()
  for _ in range(calls):
    fn()
  sync()
  return time.perf_counter() - start


def device_sync(device: str):
  return torch.cuda.synchronize if device.startswith("cuda") else (lambda: None)


def uniform_actions(nstep: int, nworld: int, device: str = "cpu", nu: int = NU) -> torch.Tensor:
  """(nstep, nworld, nu) uniform random actions in [-1, 1] from a generator seeded 0 on `device` (nu: the
  robot's actions, the MyoHand's 45 by default).

  The benchmark's trajectories: the same arguments give the same actions, so the env, raw physics and rollout
  timings of one batch follow the same controls (the rollout's CPU draw equals the env's on the CPU).
  """
  generator = torch.Generator(device=device).manual_seed(0)
  return torch.rand(nstep, nworld, nu, device=device, generator=generator) * 2 - 1


def _physics_cfg(backend: str, args: BenchArgs) -> PhysicsCfg:
  return PhysicsCfg(
    backend=backend,
    nconmax=args.nconmax,
    njmax=args.njmax,
    ccd_iterations=args.ccd_iterations,
    ccd_block_dim=args.ccd_block_dim,
    multiccd=args.multiccd,
    multiccd_objects=tuple(args.multiccd_objects),
    multiccd_njmax=args.multiccd_njmax,
    skip_unused_kernels=args.skip_unused_kernels,
    concurrent_groups=args.concurrent_groups,
  )


class EnvTimer:
  """Times one env and its backend's raw physics over the same trajectory; `sample()` adds one timing of each.

  From the pre-grasp, under the same controls. Without `episode_resets`, termination and time-out are switched
  off for the measurement, so every world runs from its pre-grasp without a reset, as the rollout baseline does;
  with it, random-policy episodes end after a dozen steps and restart from the contact-heavy pre-grasp, as in
  training.
  """

  def __init__(self, tasks: str, nworld: int, device: str, backend: str, args: BenchArgs):
    targets = {"targets": args.targets} if args.targets else {}
    cfg = env_cfg(tasks=(tasks,), num_envs=nworld, device=device, physics=_physics_cfg(backend, args), world_order=args.world_order, **targets)
    if not args.episode_resets:
      cfg.episode_length = args.warmup + 2 * args.steps + args.profile_steps + 1
      cfg.terminations = TerminationCfg(object_fail=math.inf, hand_fail=math.inf)
    self.tasks, self.nworld, self.device, self.backend, self.args = tasks, nworld, device, backend, args
    if device.startswith("cuda"):
      torch.cuda.reset_peak_memory_stats(device)
    self.env = env = MyoDexEnv(cfg)
    self.actions = uniform_actions(args.warmup + args.steps, nworld, device, env.num_actions)
    self.sync = device_sync(device)
    for k in range(args.warmup):
      env.step(self.actions[k])
    self.timed = self.actions[args.warmup :]
    self.ctrls = [env.actions_to_ctrl(a).to(env.physics.ctrl.device) for a in self.timed]
    self.env_s: list[float] = []
    self.raw_s: list[float] = []

  def _env_run(self) -> float:
    self.env.reset()
    it = iter(self.timed)
    # As rsl-rl's runner collects its samples: without autograd's bookkeeping.
    with torch.inference_mode():
      return timed(lambda: self.env.step(next(it)), self.args.steps, self.sync)

  def _raw_run(self) -> float:
    self.env.reset()
    p, it = self.env.physics, iter(self.ctrls)

    def raw_step():
      p.ctrl.copy_(next(it))
      p.step()

    return timed(raw_step, self.args.steps, self.sync)

  def sample(self) -> None:
    self.env_s.append(self._env_run())
    self.raw_s.append(self._raw_run())

  def row(self) -> dict:
    """The medians of the timings so far, the buffers used, the env's own ms per step and the GPU memory."""
    args, n, p = self.args, self.nworld, self.env.physics
    row = {"tasks": self.tasks, "nworld": n, "backend": self.backend, "episode_resets": args.episode_resets}
    row["env_samples"] = [n * args.steps / t for t in self.env_s]
    row["raw_samples"] = [n * args.steps / t for t in self.raw_s]
    row["env_steps_per_s"] = float(np.median(row["env_samples"]))
    row["raw_steps_per_s"] = float(np.median(row["raw_samples"]))
    row["env_over_raw"] = row["env_steps_per_s"] / row["raw_steps_per_s"]
    overflow = p.overflow()
    row["overflow"] = overflow.messages
    row["buffers"] = {"nconmax": args.nconmax, "njmax": args.njmax, "multiccd_njmax": args.multiccd_njmax}
    row["ncon_max_total"] = overflow.ncon_max
    row["nefc_max"] = overflow.nefc_max
    # The env's own work: the same steps with the physics call left out (the state then stays at the pre-grasp).
    physics_step = p.step
    p.step = lambda: None
    try:
      row["terms_ms_per_step"] = 1e3 * min(self._env_run() for _ in range(args.repeats)) / args.steps
    finally:
      p.step = physics_step
    if args.profile_steps > 0 and self.device.startswith("cuda"):
      self.env.reset()
      # Task names may hold a family's slash (adroit/cup-drink1), which must not make a folder of the name.
      tasks = re.sub(r"[^A-Za-z0-9._-]+", "_", self.tasks)
      path = Path(args.out).with_name(f"{Path(args.out).stem}_profile_{tasks}_{n}.txt")
      row["profile"] = profile_kernels(self.env, self.actions[: args.profile_steps], path)
    if self.device.startswith("cuda"):
      import warp as wp

      # MuJoCo Warp allocates from Warp's memory pool, which torch's allocator statistics do not see. Its buffers
      # are allocated once, before the graph is captured, so what the pool holds now is this env's peak; the
      # pool's high-water mark cannot be reset and would carry an earlier, larger batch of the same process.
      peak = wp.get_mempool_used_mem_current(self.device) + torch.cuda.max_memory_allocated(self.device)
      row["peak_memory_per_world_mb"] = peak / n / 2**20
    return row


def profile_kernels(env: MyoDexEnv, actions: torch.Tensor, path: Path) -> str:
  """Profiles env steps under `actions` (nstep, nworld, nu) and writes the operations sorted by their own time.

  On CUDA, CUPTI sees every kernel, MuJoCo Warp's graph-launched ones too, and the table is sorted by GPU time;
  on the CPU it lists torch's operations by CPU time (the MuJoCo C physics shows only as the time around them).
  """
  from torch.profiler import ProfilerActivity, profile

  cuda = str(env.device).startswith("cuda")
  activities = [ProfilerActivity.CPU, ProfilerActivity.CUDA] if cuda else [ProfilerActivity.CPU]
  with profile(activities=activities) as prof:
    for a in actions:
      env.step(a)
    device_sync(str(env.device))()
  path.parent.mkdir(parents=True, exist_ok=True)
  sort_by = "self_device_time_total" if cuda else "self_cpu_time_total"
  path.write_text(prof.key_averages().table(sort_by=sort_by, row_limit=40, max_name_column_width=70))
  return str(path)


class RolloutTimer:
  """MuJoCo C `mujoco.rollout` on all cores from the pre-grasp, under the env's timed controls (no resets).

  Each world steps its own object's model, as in the env. `mujoco.rollout` takes one MjData per thread for every
  world, and it checks only the state sizes of the models: an MjData of one object's model is too small for an
  object with more geoms. The threads' MjData are therefore made from the mixed model, whose arrays are at least
  as large as any object's (the MuJoCo C backend does the same).

  `mujoco.rollout` takes its inputs ahead of time, so it cannot apply the Adroit's bias compensation, a force of
  each control step's state: on the Adroit tasks it times the same physics without it (other trajectories).
  """

  def __init__(self, tasks: str, nworld: int, args: BenchArgs):
    import mujoco
    from mujoco import rollout

    from myodex_warp.envs.myodex_env import assign_worlds
    from myodex_warp.sim import mixed as mixed_lib
    from myodex_warp.sim.scene import load_task

    self.tasks, self.nworld, self.args = tasks, min(nworld, args.rollout_max_worlds), args
    nworld = self.nworld
    scenes = [load_task(t) for t in registry.resolve(tasks)]
    world_task = assign_worlds(len(scenes), nworld)
    mixed = mixed_lib.build_for_worlds(scenes, world_task)
    self.models = mixed_lib.world_models(mixed, args.ccd_iterations, args.multiccd, args.multiccd_objects)
    self.nthread = os.cpu_count() or 1
    self.data = [mujoco.MjData(mixed.model) for _ in range(self.nthread)]
    spec = mujoco.mjtState.mjSTATE_FULLPHYSICS
    self.state = np.zeros((nworld, mujoco.mj_stateSize(self.models[0], spec)))
    for w, t in enumerate(world_task):
      d = mujoco.MjData(self.models[w])
      d.qpos[:] = scenes[t].qpos_init
      d.qvel[:] = scenes[t].qvel_init
      mujoco.mj_getState(self.models[w], d, self.state[w], spec)
    # The env's timed actions (same seed) mapped to controls as the env maps them, held for 10 physics steps.
    robot = scenes[0].robot
    actions = uniform_actions(args.warmup + args.steps, nworld, nu=robot.nu)[args.warmup :]
    ctrl = control_mapping(robot.control, self.models[0], "cpu")(actions).permute(1, 0, 2).double().numpy()
    self.control = np.repeat(ctrl, 10, axis=1)
    self.pool = rollout.Rollout(nthread=self.nthread)
    self.pool.rollout(self.models, self.data, self.state, self.control[:, :10], nstep=10)
    self.samples: list[float] = []

  def sample(self) -> None:
    start = time.perf_counter()
    self.pool.rollout(self.models, self.data, self.state, self.control, nstep=10 * self.args.steps)
    self.samples.append(self.nworld * self.args.steps / (time.perf_counter() - start))

  def row(self) -> dict:
    self.pool.close()
    return {"tasks": self.tasks, "nworld": self.nworld, "backend": "rollout", "nthread": self.nthread,
            "env_steps_per_s": float(np.median(self.samples)), "env_samples": self.samples}


def bench_train(tasks: str, nworld: int, device: str, args: BenchArgs) -> dict:
  """PPO training samples/s (collection and update) with the gpu preset's algorithm at `nworld` worlds."""
  import tempfile

  from myodex_warp.training.config import gpu_preset
  from myodex_warp.training.runner import METRICS, read_jsonl, train

  cfg = gpu_preset((tasks,))
  cfg.device = device
  cfg.env.num_envs = nworld
  cfg.env.world_order = args.world_order
  cfg.env.physics = _physics_cfg("auto", args)
  cfg.runner.max_samples = 0
  cfg.runner.max_iterations = args.train_iterations + 1
  cfg.runner.save_interval = cfg.runner.max_iterations
  with tempfile.TemporaryDirectory() as tmp:
    cfg.runner.log_root = tmp
    cfg.runner.run_name = "bench"
    result = train(cfg)
    records = read_jsonl(result.run_dir / METRICS)[1:]
  per_iteration = cfg.env.num_envs * cfg.runner.num_steps_per_env
  seconds = sum(per_iteration / r["samples_per_s"] for r in records)
  collect = sum(r["collect_s"] for r in records)
  return {
    "tasks": tasks,
    "nworld": nworld,
    "backend": "train",
    "env_steps_per_s": per_iteration * len(records) / seconds,
    "collect_steps_per_s": per_iteration * len(records) / collect,
    "update_s_per_iteration": sum(r["update_s"] for r in records) / len(records),
    "iterations": len(records),
  }


def machine_info(device: str) -> dict:
  import mujoco
  import warp as wp

  info = {"python": platform.python_version(), "torch": torch.__version__, "mujoco": mujoco.__version__, "warp": wp.__version__, "cpu": platform.processor() or platform.machine(), "cpu_count": os.cpu_count(), "date": time.strftime("%Y-%m-%d")}
  if device.startswith("cuda"):
    info["gpu"] = torch.cuda.get_device_name(device)
    info["cuda"] = torch.version.cuda
    info["driver"] = _nvidia_driver()
  return info


def _nvidia_driver() -> str:
  """The NVIDIA driver version as nvidia-smi reports it, or "unknown"."""
  import subprocess

  try:
    run = subprocess.run(["nvidia-smi", "--query-gpu=driver_version", "--format=csv,noheader"], capture_output=True, text=True, timeout=30)
  except (OSError, subprocess.TimeoutExpired):
    return "unknown"
  return run.stdout.strip().splitlines()[0] if run.returncode == 0 and run.stdout.strip() else "unknown"


# How often a task's own batch (`--single-tasks`) is timed again with doubled buffers after an overflow.
SINGLE_REFITS = 2


def time_batch(tasks: str, n: int, device: str, backends: tuple[str, ...], args: BenchArgs) -> list[dict]:
  """The rows of one batch: each backend's env and raw physics, and the rollout baseline if asked for."""
  timers: list[EnvTimer | RolloutTimer] = [EnvTimer(tasks, n, device, backend, args) for backend in backends]
  if args.rollout_baseline:
    timers.append(RolloutTimer(tasks, n, args))
  # Alternating the measurements spreads a slow spell of the machine over all of them.
  for _ in range(args.repeats):
    for timer in timers:
      timer.sample()
  rows = []
  for timer in timers:
    rows.append(timer.row())
    _print_row(rows[-1])
  # The batch's buffers go back to the memory pools before the next batch is built and measured. torch's
  # cached blocks are returned to the driver as well: MuJoCo Warp allocates from Warp's own pool and cannot
  # use them, and at 32768 worlds the training row's env did not fit beside the cache of the timed one.
  del timers
  gc.collect()
  if device.startswith("cuda"):
    torch.cuda.empty_cache()
  return rows


def doubled_buffers(args: BenchArgs) -> BenchArgs:
  """`args` with twice the contacts and constraint rows per world."""
  rows = None if args.multiccd_njmax is None else 2 * args.multiccd_njmax
  return replace(args, nconmax=2 * args.nconmax, njmax=2 * args.njmax, multiccd_njmax=rows)


def main(args: BenchArgs) -> dict:
  device = check_device(args.device)
  on_cuda = device.startswith("cuda")
  sizes = args.sizes or ((1024, 4096, 8192, 16384) if on_cuda else (8, 32))
  backends = args.backends or (("warp",) if on_cuda else ("mujoco", "warp"))
  if args.steps < 1:
    raise MyoDexError(f"--steps must be at least 1, got {args.steps}")
  if args.repeats < 1:
    raise MyoDexError(f"--repeats must be at least 1, got {args.repeats}")
  check_ccd_block_dim(args.ccd_block_dim)
  task_sets = list(args.task_sets)
  if args.single_tasks:
    for tasks in args.task_sets:
      names = [t.name for t in registry.resolve(tasks)]
      task_sets += [name for name in names if len(names) > 1 and name not in task_sets]
  singles = set(task_sets) - set(args.task_sets)
  rows = []
  for tasks in task_sets:
    for n in sizes:
      batch = time_batch(tasks, n, device, backends, args)
      # A task's own batch is what its mixed batch is measured against, so it must not overflow. All its worlds
      # hold the same grasp, while in a mixed batch the busy worlds borrow the slots that the others leave free,
      # so the buffers that fit the mixed batch may not fit a task alone (mug-drink3 at 8192 worlds).
      fitted = args
      for _ in range(SINGLE_REFITS):
        if tasks not in singles or not any(r.get("overflow") for r in batch):
          break
        fitted = doubled_buffers(fitted)
        print(f"{tasks}: its buffers overflowed; timing it again with nconmax {fitted.nconmax}, njmax {fitted.njmax}, "
              f"multiccd_njmax {fitted.multiccd_njmax}")  # fmt: skip
        batch = time_batch(tasks, n, device, backends, fitted)
      rows += batch
      if args.train_iterations > 0:
        rows.append(bench_train(tasks, n, device, args))
        _print_row(rows[-1])
  result = {"machine": machine_info(device), "args": asdict(args), "rows": rows}
  if args.single_tasks:
    result["mixed_over_single"] = mixed_over_single(rows, args.task_sets)
    for entry in result["mixed_over_single"]:
      _print_mixed(entry)
  Path(args.out).parent.mkdir(parents=True, exist_ok=True)
  Path(args.out).write_text(json.dumps(result, indent=1))
  print(f"wrote {args.out}")
  return result


def mixed_over_single(rows: list[dict], task_sets: tuple[str, ...]) -> list[dict]:
  """Each mixed batch's env and raw speed against its tasks' own batches of the same size and backend.

  Against their harmonic mean: the speed of the same worlds, in the mixed batch's equal shares, stepped as one
  batch a task, one after another (`*_mixed_over_single`); and against the fastest task's batch, the cheapest
  object's (`*_mixed_over_fastest`). A mixed batch steps every object's model in each world, so it is as fast
  as the objects it holds and no faster (docs/performance.md).
  """
  timed = {(r["tasks"], r["nworld"], r["backend"]): r for r in rows if "raw_steps_per_s" in r}
  out = []
  for tasks in task_sets:
    names = [t.name for t in registry.resolve(tasks)]
    if len(names) < 2:
      continue
    for (batch, n, backend), mixed in timed.items():
      if batch != tasks:
        continue
      singles = {name: timed[(name, n, backend)] for name in names}
      entry = {"tasks": tasks, "nworld": n, "backend": backend, "ntasks": len(names)}
      # The batches whose buffers overflowed even so: their speeds are of wrong physics, and so is the ratio.
      entry["overflowed"] = [name for name, r in {tasks: mixed, **singles}.items() if r.get("overflow")]
      for key in ("env", "raw"):
        speeds = {name: r[f"{key}_steps_per_s"] for name, r in singles.items()}
        harmonic = len(speeds) / sum(1 / v for v in speeds.values())
        fastest = max(speeds, key=speeds.get)
        entry[f"{key}_single_harmonic"] = harmonic
        entry[f"{key}_mixed_over_single"] = mixed[f"{key}_steps_per_s"] / harmonic
        entry[f"{key}_fastest_single"] = fastest
        entry[f"{key}_mixed_over_fastest"] = mixed[f"{key}_steps_per_s"] / speeds[fastest]
      out.append(entry)
  return out


def _print_mixed(entry: dict) -> None:
  print(f"{entry['tasks'][:24]:<24} {entry['nworld']:>6} {entry['backend']:<8} mixed over its {entry['ntasks']} tasks' own batches "
        f"(harmonic mean): env {entry['env_mixed_over_single']:.2f}, raw {entry['raw_mixed_over_single']:.2f}; over the fastest "
        f"({entry['env_fastest_single']}): env {entry['env_mixed_over_fastest']:.2f}"
        + (f"; not comparable, these batches overflowed: {', '.join(entry['overflowed'])}" if entry["overflowed"] else ""))


def _print_row(row: dict) -> None:
  raw = f"{row['raw_steps_per_s']:>12,.0f}" if "raw_steps_per_s" in row else f"{'':>12}"
  ratio = f"{row['env_over_raw']:>6.2f}" if "env_over_raw" in row else f"{'':>6}"
  terms = f"  terms {row['terms_ms_per_step']:.2f} ms" if "terms_ms_per_step" in row else ""
  if "collect_steps_per_s" in row:
    terms = f"  collection {row['collect_steps_per_s']:,.0f} samples/s, update {row['update_s_per_iteration']:.2f} s/iteration"
  print(f"{row['tasks'][:24]:<24} {row['nworld']:>6} {row['backend']:<8} env {row['env_steps_per_s']:>12,.0f} ctrl/s  raw {raw}  env/raw {ratio}{terms}")
