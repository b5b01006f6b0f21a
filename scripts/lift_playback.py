"""Whether a policy lifts the object, and how far from its target it then is: what S, E and O do not show.

A checkpoint is played back from the pre-grasp in the env it was trained in (`myodex rollout`'s, deterministic
actions), one episode a world. Printed per world: the object COM's highest rise over its height in the pre-grasp,
the steps that earn the lift bonus (object and target both 2 cm above the object's rest), the object's error and
the robot's hand points' mean distance to it (`fingertips_to_object`'s d) at a few steps, and the episode's length;
in the JSON also, at those steps, the object's offset from its target and the palm's (`Robot.palm_body`) from the
reference's palm at the frame the arm follows (MyoDM only: TCDM's references hold no hand pose). A policy that
holds the object still scores the same S as one that lifts it beside its target; this tells them apart.

    python scripts/lift_playback.py --checkpoint docs/bench/h200_2026-12-19_recipe_round1/ham_stiff/latest.pt \\
      --task hammer-use1
"""

from __future__ import annotations

import argparse
import json

import mujoco
import numpy as np

from myodex_warp.files import atomic_write_text
from myodex_warp.training.rollout import RolloutEnvArgs, make_policy, rollout_env, run_rollout


def main() -> None:
  parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
  parser.add_argument("--checkpoint", required=True)
  parser.add_argument("--task", required=True, help="task name, MyoSuite id or split (comma-separated for a mix)")
  parser.add_argument("--worlds", type=int, default=1)
  parser.add_argument("--physics", default="mujoco", help="auto, warp or mujoco")
  parser.add_argument("--error-steps", type=int, nargs="*", default=[17, 30, 50], help="steps whose object error is printed")
  parser.add_argument("--json", default="")
  args = parser.parse_args()
  env = rollout_env(RolloutEnvArgs(task=args.task, physics=args.physics), args.worlds, args.checkpoint)
  steps = env.max_episode_length
  arrays = run_rollout(env, make_policy(env, args.checkpoint), steps).arrays()
  rows = []
  for w in range(env.num_envs):
    scene = env.scenes[env.world_task_np[w]]
    data = mujoco.MjData(scene.model)
    data.qpos[:] = scene.qpos_init
    mujoco.mj_kinematics(scene.model, data)
    start_z = float(data.xipos[scene.object_body, 2])
    done = np.nonzero(arrays["done"][:, w])[0]
    length = int(done[0]) + 1 if len(done) else steps
    points = [scene.model.body(b).id for b in env.robot.point_bodies]
    fingertips, objects, palms = [], [], []
    for t in range(length):
      data.qpos[:] = arrays["qpos"][t, w]
      mujoco.mj_kinematics(scene.model, data)
      fingertips.append(float(np.linalg.norm(data.xipos[points] - data.xipos[scene.object_body], axis=1).mean()))
      objects.append(data.xipos[scene.object_body].copy())
      palms.append(data.xipos[scene.wrist_body].copy())
    offsets = {}
    for t in args.error_steps:
      if t > length:
        continue
      offset = {"object_m": (objects[t - 1] - arrays["target"][t - 1, w, :3]).tolist()}
      if scene.reference_qpos is not None:
        # After step t the reference clock reads t; the arm follows the pre-grasp's frame until it gets there.
        frame = min(max(t, scene.pregrasp_frame), scene.reference.nframe - 1)
        data.qpos[:] = scene.reference_qpos[frame]
        mujoco.mj_kinematics(scene.model, data)
        offset["palm_m"] = (palms[t - 1] - data.xipos[scene.wrist_body]).tolist()
      offsets[str(t)] = offset
    lift = arrays.get("reward_lift_bonus", np.zeros_like(arrays["reward"]))[:length, w]
    row = {
      "task": scene.name,
      "world": w,
      "length": length,
      "rise_max_m": float(max(o[2] for o in objects)) - start_z,
      "lift_bonus_steps": int((lift > 0).sum()),
      "error_m": {str(t): float(arrays["pos_err"][t - 1, w]) for t in args.error_steps if t <= length},
      "fingertips_m": {str(t): fingertips[t - 1] for t in args.error_steps if t <= length},
      "offsets": offsets,
    }
    rows.append(row)
    errors = ", ".join(f"step {t} {100 * e:.1f} cm (fingertips {100 * row['fingertips_m'][t]:.1f})" for t, e in row["error_m"].items())
    print(
      f"{row['task']:20s} world {w}: highest rise {100 * row['rise_max_m']:5.1f} cm, lift bonus on {row['lift_bonus_steps']} "
      f"of {length} steps; object error {errors}",
      flush=True,
    )
  if args.json:
    atomic_write_text(args.json, json.dumps({"args": vars(args), "worlds": rows}, indent=1))


if __name__ == "__main__":
  main()
