"""How often random muscle actions lift the object: what PPO's exploration can find before any learning.

The env is training's (MuJoCo C, from the pre-grasp, the task's early ends), with the arm's actions at 0, so that
under `--arm residual` the arm follows the reference's arm pose, and random actions on the 39 muscles only. Each
`--noise` is a process for those actions, every one of them N(mean, std²) at each step:

- `white:STD`: drawn anew each control step, as a Gaussian policy's sampling does;
- `ar:STD:RHO`: an AR(1) process, a_t = mean + RHO (a_{t-1} - mean) + sqrt(1 - RHO²) STD ε_t, started from its
  stationary law at each reset (RHO 0.95 keeps a draw for about 20 steps, 0.4 s);
- `zero`: the action 0 (every muscle at MyoSuite's 0.076).

Printed per task: the object's rise over its height at an episode's first step (median and 90th percentile of the
episodes' highest), the share of episodes that raise it 2 cm or more, the share of steps that earn the lift bonus
(object and target 2 cm above the object's rest) and the episodes' median length.

`--search-generations G` asks instead what a search finds that noise does not: the cross-entropy method over one
action held for a whole episode (the 39 muscles' and, with `--search-arm-std`, the arm's too), all worlds on one
task at a time, each generation's elites scored by their steps within 2 cm of the target plus 10 × the object's
rise in metres. Printed per generation: the highest rise, how many episodes rose 2 cm, and whether the fingertips'
mean distance to the object after 10 steps (`fingertips_to_object`'s d) goes with the rise (their correlation).

    python scripts/exploration_lift.py --no-skin-mass --servo-gain 100 --json docs/bench/cpu_2026-12-19_exploration_lift_stiff.json
    python scripts/exploration_lift.py --tasks hammer-use1 --no-skin-mass --servo-gain 100 --search-generations 8
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math

import numpy as np
import torch

from myodex_warp.envs.config import EnvCfg
from myodex_warp.envs.myodex_env import MyoDexEnv
from myodex_warp.errors import MyoDexError
from myodex_warp.files import atomic_write_text
from myodex_warp.mdp.actions import ActionCfg
from myodex_warp.mdp.rewards import fingertip_distance
from myodex_warp.sim.mount import MountCfg
from myodex_warp.sim.physics import PhysicsCfg
from myodex_warp.sim.robots import MYOHAND


def parse_noise(spec: str) -> tuple[str, float, float]:
  """`zero`, `white:STD` or `ar:STD:RHO` to (kind, std, rho)."""
  kind, *values = spec.split(":")
  shapes = {"zero": 0, "white": 1, "ar": 2}
  if kind not in shapes or len(values) != shapes[kind]:
    raise MyoDexError(f"noise {spec!r} is not one of zero, white:STD, ar:STD:RHO")
  std, rho = (float(v) for v in (*values, 0.0, 0.0)[:2])
  if std < 0.0 or not 0.0 <= rho < 1.0:
    raise MyoDexError(f"noise {spec!r}: give STD >= 0 and RHO in [0, 1)")
  return kind, std, rho


def explore(env: MyoDexEnv, kind: str, std: float, rho: float, mean: float, steps: int, seed: int) -> dict:
  """Steps `env` for `steps` control steps under the noise process; per task, what its finished episodes did."""
  generator = torch.Generator().manual_seed(seed)
  n, nu, narm = env.num_envs, env.num_actions, MYOHAND.narm

  def draw(rows: int) -> torch.Tensor:
    return torch.randn(rows, nu, generator=generator)

  def muscles(a: torch.Tensor) -> torch.Tensor:
    # The arm's actions stay 0: the residual arm then follows the reference.
    a = a.clone()
    a[:, :narm] = 0.0
    return a

  env.reset(seed=seed)
  eps = draw(n)
  start_z = torch.zeros(n)
  top_z = torch.zeros(n)
  fresh = torch.ones(n, dtype=torch.bool)
  length = torch.zeros(n)
  tasks = env.world_task.cpu().numpy()
  rises: dict[int, list[float]] = {int(t): [] for t in np.unique(tasks)}
  lengths: dict[int, list[float]] = {int(t): [] for t in np.unique(tasks)}
  world_task = torch.as_tensor(tasks)
  lift_steps = torch.zeros(len(rises))
  task_steps = torch.zeros(len(rises))
  for _ in range(steps):
    if kind == "white":
      eps = draw(n)
    elif kind == "ar":
      eps = rho * eps + math.sqrt(1.0 - rho * rho) * draw(n)
    action = torch.zeros(n, nu) if kind == "zero" else muscles(mean + std * eps)
    result = env.step(action)
    z = result.ctx.obj_pos[:, 2].cpu()
    start_z = torch.where(fresh, z, start_z)
    top_z = torch.where(fresh, z, torch.maximum(top_z, z))
    fresh[:] = False
    length += 1
    lift_steps.index_add_(0, world_task, (result.terms["lift_bonus"].cpu() > 0).float())
    task_steps.index_add_(0, world_task, torch.ones(n))
    done = (result.terminated | result.time_out).cpu()
    for w in torch.nonzero(done).flatten().tolist():
      rises[int(tasks[w])].append(float(top_z[w] - start_z[w]))
      lengths[int(tasks[w])].append(float(length[w]))
    length[done] = 0
    fresh |= done
    if kind == "ar" and done.any():
      eps[done] = draw(int(done.sum()))
  out = {}
  for t, values in rises.items():
    r = np.asarray(values)
    out[env.table.names[t]] = {
      "episodes": len(r),
      "rise_median_m": float(np.median(r)) if len(r) else None,
      "rise_p90_m": float(np.percentile(r, 90)) if len(r) else None,
      "rise_max_m": float(r.max()) if len(r) else None,
      "lifted_2cm": float(np.mean(r >= 0.02)) if len(r) else None,
      "lift_bonus_steps": float(lift_steps[t] / task_steps[t]),
      "length_median": float(np.median(lengths[t])) if len(r) else None,
    }
  return out


def search_held(env: MyoDexEnv, generations: int, elites: int, arm_std: float, seed: int) -> list[dict]:
  """The cross-entropy method over one (nu,) action held for an episode, every world of `env` (one task) a
  candidate; the arm's entries stay 0 when `arm_std` is 0."""
  generator = torch.Generator().manual_seed(seed)
  n, nu, narm = env.num_envs, env.num_actions, MYOHAND.narm
  mean = torch.zeros(nu)
  std = torch.ones(nu)
  std[:narm] = arm_std
  rows = []
  for generation in range(generations):
    actions = (mean + std * torch.randn(n, nu, generator=generator)).clamp(-1.0, 1.0)
    env.reset(seed=seed + generation)
    alive = torch.ones(n, dtype=torch.bool)
    start_z, rise, near, tips = None, torch.zeros(n), torch.zeros(n), torch.zeros(n)
    for step in range(env.max_episode_length):
      # A world whose episode has ended restarts at the pre-grasp; it keeps the score its first episode made.
      result = env.step(actions)
      ctx = result.ctx
      z = ctx.obj_pos[:, 2]
      start_z = z.clone() if start_z is None else start_z
      rise = torch.where(alive, torch.maximum(rise, z - start_z), rise)
      near += (alive & (ctx.pos_err < 0.02)).float()
      if step == 9:
        tips = fingertip_distance(ctx)
      alive &= ~(result.terminated | result.time_out)
      if not alive.any():
        break
    elite = torch.argsort(near + 10.0 * rise, descending=True)[:elites]
    rows.append(
      {
        "generation": generation,
        "rise_max_m": float(rise.max()),
        "lifted_2cm": int((rise >= 0.02).sum()),
        "near_steps_max": int(near.max()),
        "fingertips_m_elite": float(tips[elite].mean()),
        "fingertips_m_all": float(tips.mean()),
        "corr_fingertips_rise": float(np.corrcoef(tips.numpy(), rise.numpy())[0, 1]),
      }
    )
    mean = actions[elite].mean(0)
    std = actions[elite].std(0) + 0.05
    if arm_std == 0.0:
      std[:narm] = 0.0
  return rows


def main() -> None:
  parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
  parser.add_argument("--tasks", nargs="*", default=["hammer-use1", "stamp-stamp1", "cup-drink1", "airplane-pass1"])
  parser.add_argument("--worlds", type=int, default=64, help="worlds, shared among the tasks")
  parser.add_argument("--steps", type=int, default=150, help="control steps of the batch (episodes restart)")
  parser.add_argument("--noise", nargs="*", default=["zero", "white:0.2", "white:1.0", "ar:0.5:0.95", "ar:1.0:0.95", "ar:1.0:0.99"])
  parser.add_argument("--mean", type=float, default=0.0, help="the muscles' mean action")
  parser.add_argument("--arm", default="residual", help="the arm's mapping: residual (along the reference) or absolute")
  parser.add_argument("--arm-scale", type=float, default=0.2)
  parser.add_argument("--no-skin-mass", action="store_true", help="the mount's hidden skin mesh massless (sim/mount.py)")
  parser.add_argument("--servo-gain", type=float, default=1.0, help="the mount's servos this many times as stiff")
  parser.add_argument("--threads", type=int, default=2)
  parser.add_argument("--seed", type=int, default=0)
  parser.add_argument("--search-generations", type=int, default=0, help="CEM over held actions instead of noise")
  parser.add_argument("--search-elites", type=int, default=8)
  parser.add_argument("--search-arm-std", type=float, default=0.0, help="the arm's initial std in the search (0: arm at 0)")
  parser.add_argument("--json", default="")
  args = parser.parse_args()
  try:
    noises = [(spec, *parse_noise(spec)) for spec in args.noise]
  except MyoDexError as e:
    parser.error(str(e))
  cfg = EnvCfg(
    tasks=tuple(args.tasks),
    num_envs=args.worlds,
    physics=PhysicsCfg(backend="mujoco", nthread=args.threads),
    mount=MountCfg(skin_mass=not args.no_skin_mass, servo_gain=args.servo_gain),
    actions=ActionCfg(arm=args.arm, arm_scale=args.arm_scale),
  )
  results: dict[str, dict] = {}
  if args.search_generations:
    for task in args.tasks:
      env = MyoDexEnv(dataclasses.replace(cfg, tasks=(task,)))
      rows = search_held(env, args.search_generations, args.search_elites, args.search_arm_std, args.seed)
      results.setdefault("search", {})[task] = rows
      for r in rows:
        print(
          f"{task:20s} generation {r['generation']}: highest rise {100 * r['rise_max_m']:4.1f} cm, {r['lifted_2cm']} of "
          f"{args.worlds} rose 2 cm, at most {r['near_steps_max']} steps within 2 cm; fingertips after 10 steps "
          f"{100 * r['fingertips_m_elite']:.1f} cm (elites) / {100 * r['fingertips_m_all']:.1f} cm (all), "
          f"correlation with the rise {r['corr_fingertips_rise']:+.2f}",
          flush=True,
        )
  else:
    env = MyoDexEnv(cfg)
    for spec, kind, std, rho in noises:
      rows = explore(env, kind, std, rho, args.mean, args.steps, args.seed)
      results.setdefault("noise", {})[spec] = rows
      for task, r in rows.items():
        if not r["episodes"]:
          print(f"{spec:12s} {task:20s} no episode ended within {args.steps} steps", flush=True)
          continue
        print(
          f"{spec:12s} {task:20s} rise p50 {100 * r['rise_median_m']:5.1f} p90 {100 * r['rise_p90_m']:5.1f} cm  "
          f"lifted 2 cm {r['lifted_2cm']:.2f} of {r['episodes']}  lift bonus {r['lift_bonus_steps']:.3f} of steps  "
          f"length {r['length_median']:.0f}",
          flush=True,
        )
  if args.json:
    atomic_write_text(args.json, json.dumps({"args": vars(args), **results}, indent=1))


if __name__ == "__main__":
  main()
