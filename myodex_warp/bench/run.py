"""`myodex bench`: throughput of raw physics, of the environment and of the MuJoCo C baseline, side by side.

Every figure of one run comes from the same machine and the same models, so ratios between rows are
meaningful; absolute numbers name the device they ran on. For each batch size and task set it measures

  env           MyoDexEnv.step control steps/s with random actions, on each requested physics backend
  raw           that backend's physics step alone (10 physics steps per control step; on CUDA the captured
                graph of mujoco_warp.step) on the env's own model, over the same trajectory
  terms         the env's own work per step (actions to controls, task terms, resets) with the physics
                call left out, in ms: what separates env from raw
  train         PPO training samples/s, collection and update (`--train-iterations`)
  rollout       MuJoCo C `mujoco.rollout` on all CPU cores, the same scenes and the same control rate
  memory        peak GPU memory per world (CUDA only)

and prints a table and writes JSON. Physics steps/s are control steps/s times 10. With `--repeats k` the env and
raw timings alternate k times, the rollout is timed k times, and the medians are reported (every sample is in
the JSON): on a small CPU machine single timings move by 10-15 % from run to run.
"""

from __future__ import annotations

import copy
import json
import math
import os
import platform
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import torch

from myodex_warp.envs.config import EnvCfg
from myodex_warp.envs.myodex_env import NU, MyoDexEnv, actions_to_ctrl
from myodex_warp.errors import MyoDexError
from myodex_warp.mdp.terminations import TerminationCfg
from myodex_warp.sim.physics import PhysicsCfg, check_device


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
  """Time env and raw physics this many times, alternating, and the rollout as often; report the medians."""
  rollout_max_worlds: int = 2048
  """Worlds of the rollout baseline at most: its throughput is flat beyond a few hundred worlds, and 16384
  worlds on 16 cores would take half a minute per timing."""
  out: str = "bench.json"
  nconmax: int = 160
  njmax: int = 600
  ccd_iterations: int | None = None
  """Override of the models' `opt.ccd_iterations` (35) for env, raw, training and rollout alike."""
  world_order: str = "interleaved"
  """The env's `world_order` (interleaved or grouped), for env, raw and training."""


def _timed(fn, steps: int, sync) -> float:
  sync()
  start = time.perf_counter()
  for _ in range(steps):
    fn()
  sync()
  return time.perf_counter() - start


def _sync(device: str):
  return torch.cuda.synchronize if device.startswith("cuda") else (lambda: None)


def _physics_cfg(backend: str, args: BenchArgs) -> PhysicsCfg:
  return PhysicsCfg(backend=backend, nconmax=args.nconmax, njmax=args.njmax, ccd_iterations=args.ccd_iterations)


def bench_env(tasks: str, nworld: int, device: str, backend: str, args: BenchArgs) -> dict:
  """Env control steps/s, raw physics steps/s of the same backend and model, and the env's own ms per step.

  Env and raw physics run the same trajectory: from the pre-grasp, under the same controls. Without
  `episode_resets`, termination and time-out are switched off for the measurement, so every world runs from its
  pre-grasp without a reset, as the rollout baseline does; with it, random-policy episodes end after a dozen
  steps and restart from the contact-heavy pre-grasp, as in training.
  """
  cfg = EnvCfg(tasks=(tasks,), num_envs=nworld, device=device, physics=_physics_cfg(backend, args), world_order=args.world_order)
  if not args.episode_resets:
    cfg.episode_length = args.warmup + 2 * args.steps + args.profile_steps + 1
    cfg.terminations = TerminationCfg(object_fail=math.inf, hand_fail=math.inf)
  env = MyoDexEnv(cfg)
  generator = torch.Generator(device=device).manual_seed(0)
  actions = torch.rand(args.warmup + args.steps, nworld, NU, device=device, generator=generator) * 2 - 1
  sync = _sync(device)
  for k in range(args.warmup):
    env.step(actions[k])
  timed = actions[args.warmup :]
  p = env.physics
  ctrls = [env.actions_to_ctrl(a).to(p.ctrl.device) for a in timed]

  def env_run() -> float:
    env.reset()
    it = iter(timed)
    return _timed(lambda: env.step(next(it)), args.steps, sync)

  def raw_run() -> float:
    env.reset()
    it = iter(ctrls)

    def raw_step():
      p.ctrl.copy_(next(it))
      p.step()

    return _timed(raw_step, args.steps, sync)

  env_s, raw_s = [], []
  for _ in range(args.repeats):
    env_s.append(env_run())
    raw_s.append(raw_run())
  row = {"tasks": tasks, "nworld": nworld, "backend": backend, "episode_resets": args.episode_resets}
  row["env_steps_per_s"] = float(np.median([nworld * args.steps / t for t in env_s]))
  row["raw_steps_per_s"] = float(np.median([nworld * args.steps / t for t in raw_s]))
  row["env_over_raw"] = row["env_steps_per_s"] / row["raw_steps_per_s"]
  row["env_samples"] = [nworld * args.steps / t for t in env_s]
  row["raw_samples"] = [nworld * args.steps / t for t in raw_s]
  overflow = p.overflow()
  row["overflow"] = overflow.messages
  row["ncon_max_total"] = overflow.ncon_max
  row["nefc_max"] = overflow.nefc_max
  # The env's own work: the same steps with the physics call left out (the state then stays at the pre-grasp).
  physics_step = p.step
  p.step = lambda: None
  try:
    row["terms_ms_per_step"] = 1e3 * min(env_run() for _ in range(args.repeats)) / args.steps
  finally:
    p.step = physics_step
  if args.profile_steps > 0 and device.startswith("cuda"):
    env.reset()
    row["profile"] = _profile(env, actions[: args.profile_steps], Path(args.out).with_name(f"{Path(args.out).stem}_profile_{tasks}_{nworld}.txt"))
  if device.startswith("cuda"):
    import warp as wp

    # MuJoCo Warp allocates from Warp's memory pool, which torch's allocator statistics do not see.
    peak = wp.get_mempool_used_mem_high(device) + torch.cuda.max_memory_allocated(device)
    row["peak_memory_per_world_mb"] = peak / nworld / 2**20
  return row


def _profile(env: MyoDexEnv, actions: torch.Tensor, path: Path) -> str:
  """Profiles env steps on the GPU and writes the kernels sorted by their total GPU time to `path`."""
  from torch.profiler import ProfilerActivity, profile

  with profile(activities=[ProfilerActivity.CPU, ProfilerActivity.CUDA]) as prof:
    for a in actions:
      env.step(a)
    torch.cuda.synchronize()
  path.parent.mkdir(parents=True, exist_ok=True)
  path.write_text(prof.key_averages().table(sort_by="self_device_time_total", row_limit=40, max_name_column_width=70))
  return str(path)


def bench_rollout(tasks: str, nworld: int, args: BenchArgs) -> dict:
  """MuJoCo C `mujoco.rollout` on all cores from the pre-grasp, under the env's timed controls (no resets).

  Each world steps its own object's model, as in the env. `mujoco.rollout` takes one MjData per thread for every
  world, and it checks only the state sizes of the models: an MjData of one object's model is too small for an
  object with more geoms. The threads' MjData are therefore made from the mixed model, whose arrays are at least
  as large as any object's (the MuJoCo C backend does the same).
  """
  import mujoco
  from mujoco import rollout

  from myodex_warp.envs.myodex_env import assign_worlds
  from myodex_warp.sim import mixed as mixed_lib
  from myodex_warp.sim.scene import load_task
  from myodex_warp.tasks import registry

  nworld = min(nworld, args.rollout_max_worlds)
  scenes = [load_task(t) for t in registry.resolve(tasks)]
  world_task = assign_worlds(len(scenes), nworld)
  objects = registry.objects(s.task for s in scenes)
  mixed = mixed_lib.build_mixed(objects, np.array([objects.index(scenes[t].task.object) for t in world_task]))
  singles = [copy.copy(m) for m in mixed.singles]
  if args.ccd_iterations is not None:
    for m in singles:
      m.opt.ccd_iterations = args.ccd_iterations
  models = [singles[o] for o in mixed.world_object]
  nthread = os.cpu_count() or 1
  data = [mujoco.MjData(mixed.model) for _ in range(nthread)]
  spec = mujoco.mjtState.mjSTATE_FULLPHYSICS
  state = np.zeros((nworld, mujoco.mj_stateSize(models[0], spec)))
  for w, t in enumerate(world_task):
    d = mujoco.MjData(models[w])
    d.qpos[:] = scenes[t].qpos_init
    mujoco.mj_getState(models[w], d, state[w], spec)
  # The env's timed actions (same seed) mapped to controls as the env maps them, held for 10 physics steps.
  generator = torch.Generator().manual_seed(0)
  actions = (torch.rand(args.warmup + args.steps, nworld, NU, generator=generator) * 2 - 1)[args.warmup :]
  muscle = torch.tensor(models[0].actuator_dyntype == mujoco.mjtDyn.mjDYN_MUSCLE)
  ctrl = actions_to_ctrl(actions, muscle).permute(1, 0, 2).double().numpy()
  nstep = 10 * args.steps
  control = np.repeat(ctrl, 10, axis=1)
  samples = []
  with rollout.Rollout(nthread=nthread) as r:
    r.rollout(models, data, state, control[:, :10], nstep=10)
    for _ in range(args.repeats):
      start = time.perf_counter()
      r.rollout(models, data, state, control, nstep=nstep)
      samples.append(nworld * args.steps / (time.perf_counter() - start))
  return {"tasks": tasks, "nworld": nworld, "backend": "rollout", "nthread": nthread, "env_steps_per_s": float(np.median(samples)), "env_samples": samples}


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
  return {"tasks": tasks, "nworld": nworld, "backend": "train", "env_steps_per_s": per_iteration * len(records) / seconds, "iterations": len(records)}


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


def main(args: BenchArgs) -> dict:
  device = check_device(args.device)
  on_cuda = device.startswith("cuda")
  sizes = args.sizes or ((1024, 4096, 8192, 16384) if on_cuda else (8, 32))
  backends = args.backends or (("warp",) if on_cuda else ("mujoco", "warp"))
  if args.steps < 1:
    raise MyoDexError(f"--steps must be at least 1, got {args.steps}")
  if args.repeats < 1:
    raise MyoDexError(f"--repeats must be at least 1, got {args.repeats}")
  rows = []
  for tasks in args.task_sets:
    for n in sizes:
      for backend in backends:
        rows.append(bench_env(tasks, n, device, backend, args))
        _print_row(rows[-1])
      if args.train_iterations > 0:
        rows.append(bench_train(tasks, n, device, args))
        _print_row(rows[-1])
      if args.rollout_baseline:
        rows.append(bench_rollout(tasks, n, args))
        _print_row(rows[-1])
  result = {"machine": machine_info(device), "args": asdict(args), "rows": rows}
  Path(args.out).parent.mkdir(parents=True, exist_ok=True)
  Path(args.out).write_text(json.dumps(result, indent=1))
  print(f"wrote {args.out}")
  return result


def _print_row(row: dict) -> None:
  raw = f"{row['raw_steps_per_s']:>12,.0f}" if "raw_steps_per_s" in row else f"{'':>12}"
  ratio = f"{row['env_over_raw']:>6.2f}" if "env_over_raw" in row else f"{'':>6}"
  terms = f"  terms {row['terms_ms_per_step']:.2f} ms" if "terms_ms_per_step" in row else ""
  print(f"{row['tasks'][:24]:<24} {row['nworld']:>6} {row['backend']:<8} env {row['env_steps_per_s']:>12,.0f} ctrl/s  raw {raw}  env/raw {ratio}{terms}")
