"""`myodex profile-train`: where the time of a PPO iteration goes, phase by phase, on the training loop itself.

It builds the run exactly as `train/multitask.py` does (the gpu preset unless overridden), runs one warm-up
iteration and `--iterations` timed ones through the same `collect` and `update` calls, and times every phase:

  act        the policy and the value function on the observations, and the action sample (rsl-rl `act`)
  env        `RslRlVecEnv.step`, of which `physics` is the physics call (the captured graph on CUDA)
  process    rsl-rl `process_env_step` (time-out bootstrap, storage write, normaliser update)
  returns    rsl-rl `compute_returns` (GAE over the rollout)
  other      the rest of the collection: the NaN guard, the episode returns, moving the tensors
  update     rsl-rl `update` (the PPO epochs over the mini-batches)

On CUDA each phase is timed with CUDA events, so the figures are the GPU's time between the phase's start and
end, without synchronising inside an iteration. Afterwards the same env steps under uniform random actions
(the `myodex bench` trajectory, here with resets), which tells whether the states a policy visits cost more
physics, and the update is timed again on the last rollout under each of `--update-precisions`:

  fp32       torch's default float32 matmuls
  tf32       TensorFloat-32 matmuls (CUDA; on the CPU the same as fp32)
  bf16       rsl-rl's mixed precision: bfloat16 autocast of the forward pass and the loss

(`ppo.update_precision`, which the timed iterations use). With `--kernel-profile-steps`, a last few env steps
from the same states run under torch.profiler, which on CUDA lists MuJoCo Warp's kernels by GPU time: the
kernel profile of the states training visits, which cost more physics than the benchmark's trajectory.

It prints a table and writes JSON; `estimated_budget_s` is the wall-clock of the preset's whole budget from
these timings: startup, the warm-up iteration and the remaining iterations at the timed mean.
"""

from __future__ import annotations

import json
import time
from collections import defaultdict
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import torch

from myodex_warp.bench.run import device_sync, machine_info, profile_kernels, timed, uniform_actions
from myodex_warp.errors import MyoDexError, unknown_value
from myodex_warp.training import config as cfg_lib
from myodex_warp.training.config import UPDATE_PRECISIONS as PRECISIONS
from myodex_warp.training.config import TrainCfg, gpu_preset
from myodex_warp.training.precision import update_precision
from myodex_warp.training.runner import EpisodeReturns, build, collect

PHASES = ("act", "env", "physics", "process", "returns", "other", "update")


@dataclass
class TrainProfileArgs:
  """Time each phase of PPO iterations of a training run (the gpu preset unless overridden)."""

  train: TrainCfg = field(default_factory=gpu_preset)
  iterations: int = 3
  """Timed iterations, after one warm-up iteration."""
  random_steps: int = 24
  """Env steps under uniform random actions, timed after the iterations (0 skips)."""
  update_precisions: tuple[str, ...] = PRECISIONS
  """The update timed again on the last rollout under each of fp32, tf32, bf16 (empty skips)."""
  update_repeats: int = 2
  kernel_profile_steps: int = 0
  """Env steps under uniform random actions from the states training reached, profiled with torch.profiler last
  (on CUDA every kernel by GPU time); the table is written beside `out` as `<stem>_kernels.txt`. 0 skips."""
  out: str = "train_profile.json"


class PhaseClock:
  """Accumulates the time spent in wrapped methods, per label.

  On CUDA each call is bracketed by two CUDA events on the current stream, read only in `seconds()`, so no
  call waits for the device; MuJoCo Warp's stream is blocking with respect to it, so the events bracket the
  physics graph too. On the CPU everything runs synchronously and the host clock is used.
  """

  def __init__(self, device: str):
    self.cuda = device.startswith("cuda")
    self._spans: dict[str, list] = defaultdict(list)

  def _mark(self):
    if self.cuda:
      event = torch.cuda.Event(enable_timing=True)
      event.record()
      return event
    return time.perf_counter()

  def span(self, label: str, fn: Callable, *args, **kwargs):
    start = self._mark()
    out = fn(*args, **kwargs)
    self._spans[label].append((start, self._mark()))
    return out

  def wrap(self, obj, attr: str, label: str) -> None:
    """Replaces `obj.attr` by a timed call of the original, on this object only."""
    fn = getattr(obj, attr)
    setattr(obj, attr, lambda *args, **kwargs: self.span(label, fn, *args, **kwargs))

  def seconds(self) -> dict[str, float]:
    """Total seconds per label since the last call, which starts the totals afresh."""
    if self.cuda:
      torch.cuda.synchronize()
      elapsed = lambda a, b: a.elapsed_time(b) / 1e3  # noqa: E731
    else:
      elapsed = lambda a, b: b - a  # noqa: E731
    out = {label: sum(elapsed(a, b) for a, b in spans) for label, spans in self._spans.items()}
    self._spans.clear()
    return out


def _check(args: TrainProfileArgs) -> None:
  for name in ("iterations", "update_repeats"):
    if getattr(args, name) < 1:
      raise MyoDexError(f"--{name.replace('_', '-')} is {getattr(args, name)}; it must be at least 1")
  for name in ("random_steps", "kernel_profile_steps"):
    if getattr(args, name) < 0:
      raise MyoDexError(f"--{name.replace('_', '-')} is {getattr(args, name)}; give 0 (skip) or more")
  for precision in args.update_precisions:
    if precision not in PRECISIONS:
      raise unknown_value("update precision", precision, PRECISIONS)


def time_update(alg, precision: str, repeats: int, sync: Callable[[], None]) -> list[float]:
  """Seconds of each of `repeats` PPO updates of `alg` (on its current storage) in `precision`."""
  with update_precision(alg, precision):
    return [timed(alg.update, 1, sync) for _ in range(repeats)]


def main(args: TrainProfileArgs) -> dict:
  _check(args)
  t0 = time.perf_counter()
  cfg = cfg_lib.resolved(args.train)
  torch.manual_seed(cfg.seed)
  env, vec_env, runner, _ = build(cfg)
  startup_s = time.perf_counter() - t0
  device = str(env.device)
  sync = device_sync(device)
  alg, steps = runner.alg, cfg.runner.num_steps_per_env
  n = cfg_lib.samples_per_iteration(cfg)
  alg.train_mode()
  clock = PhaseClock(device)
  for obj, attr, label in ((alg, "act", "act"), (vec_env, "step", "env"), (env.physics, "step", "physics"),
                           (alg, "process_env_step", "process"), (alg, "compute_returns", "returns")):
    clock.wrap(obj, attr, label)
  obs = vec_env.get_observations().to(runner.device)
  returns = EpisodeReturns(env.num_envs, runner.device)
  iterations = []
  for k in range(args.iterations + 1):
    sync()
    start = time.perf_counter()
    rollout = clock.span("collect", collect, alg, vec_env, obs, returns, steps)
    obs = rollout.obs
    with update_precision(alg, cfg.ppo.update_precision):
      clock.span("update", alg.update)
    spans = clock.seconds()
    wall = time.perf_counter() - start
    spans["other"] = spans.pop("collect") - sum(spans[p] for p in ("act", "env", "process", "returns"))
    iterations.append({"wall_s": wall, "samples_per_s": n / wall, **{p: spans[p] for p in PHASES}})
    print(f"iteration {k}{' (warm-up)' if k == 0 else ''}: {wall:.2f} s, {n / wall:,.0f} samples/s", flush=True)
  usage = env.physics.overflow()
  mean = {key: float(np.mean([it[key] for it in iterations[1:]])) for key in ("wall_s", *PHASES)}
  result = {
    "machine": machine_info(device),
    "args": asdict(args),
    "nworld": env.num_envs,
    "samples_per_iteration": n,
    "startup_s": startup_s,
    "warmup_iteration_s": iterations[0]["wall_s"],
    "iterations": iterations,
    "mean": mean,
    "samples_per_s": n / mean["wall_s"],
    "collect_env_steps_per_s": n / mean["env"],
    # The most the iterations' physics steps (the warm-up's too) needed, to size nconmax and njmax from the states
    # a policy visits.
    "ncon_max": usage.ncon_max,
    "nefc_max": usage.nefc_max,
    "overflow": usage.messages,
  }
  total = cfg_lib.total_iterations(cfg)
  result["budget_samples"] = total * n
  result["estimated_budget_s"] = startup_s + iterations[0]["wall_s"] + (total - 1) * mean["wall_s"]
  actions = uniform_actions(args.random_steps + args.kernel_profile_steps, env.num_envs, device, env.num_actions)
  if args.random_steps > 0:
    with torch.inference_mode():
      for a in actions[: args.random_steps]:
        clock.span("env", env.step, a)
    spans = clock.seconds()
    result["random_env_steps_per_s"] = env.num_envs * args.random_steps / spans["env"]
    result["random_physics_share"] = spans["physics"] / spans["env"]
  result["update_s"] = {p: time_update(alg, p, args.update_repeats, sync) for p in args.update_precisions}
  if args.kernel_profile_steps > 0:
    path = Path(args.out).with_name(f"{Path(args.out).stem}_kernels.txt")
    with torch.inference_mode():
      result["kernel_profile"] = profile_kernels(env, actions[args.random_steps :], path)
  _print(result)
  Path(args.out).parent.mkdir(parents=True, exist_ok=True)
  Path(args.out).write_text(json.dumps(result, indent=1))
  print(f"wrote {args.out}")
  return result


def _print(result: dict) -> None:
  mean = result["mean"]
  print(f"{result['nworld']} worlds, {result['samples_per_iteration']} samples/iteration: {result['samples_per_s']:,.0f} samples/s; "
        f"startup {result['startup_s']:.1f} s, warm-up iteration {result['warmup_iteration_s']:.1f} s")
  for phase in PHASES:
    print(f"  {phase:<8} {mean[phase]:8.3f} s  {mean[phase] / mean['wall_s']:6.1%}")
  print(f"  env under the policy: {result['collect_env_steps_per_s']:,.0f} ctrl/s; busiest step: {result['ncon_max']} contacts "
        f"(MuJoCo Warp: all worlds), {result['nefc_max']} constraint rows in the busiest world")
  if "random_env_steps_per_s" in result:
    print(f"  env under random actions: {result['random_env_steps_per_s']:,.0f} ctrl/s")
  for precision, samples in result["update_s"].items():
    print(f"  update {precision}: {', '.join(f'{s:.3f}' for s in samples)} s")
  print(f"  the budget of {result['budget_samples']:,} samples: about {result['estimated_budget_s'] / 60:.1f} min")
