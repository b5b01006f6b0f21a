"""How far the MyoHand's wrist trails its reference when the arm mount's servos are given the reference arm pose.

For each task (MuJoCo C, from the pre-grasp, muscles off, arm controls = the reference's next frame), the mean and
the largest distance over the episode between the lunate's COM and where the reference frame puts it, for
MyoSuite's model and for a lighter mount: the hidden skin mesh of the body (`geom "body"`, 77 kg at the default
density) massless and every body of the mount's subtree gravity-compensated (`gravcomp` 1). Neither is an option
of the environment; this measures whether such a mount would be worth one.

`--arm-controls gravity` adds to each arm control the offset that makes its servo hold the weight and
velocity-dependent forces of the current state that gravity compensation leaves
(`(qfrc_bias - qfrc_gravcomp) / kp`, clipped by MuJoCo to the ctrlrange): a feedforward a policy could learn, to
see how much of the lag the servos' limits leave. `--lead N` sets the arm's targets to the reference's pose N
frames ahead instead of the next frame's, a lead a policy could learn as well. `--gain K` adds K times the arm's
distance from its target, `K (target - qpos)`, to each arm control: feedback that a policy, which observes
`qpos - reference`, could learn too, pushing each servo as hard as its ctrlrange allows once K is large. `--pace P` plays the reference P times slower
(frames interpolated; 2 is TCDM's 25 Hz) over P times as many steps, so the same motion is measured.
`--no-skin-mass` and `--servo-gain G` measure the environment's `--env.mount` of the same flags (`sim/mount.py`)
in place of MyoSuite's, beside the same lighter mount. `--hold-pregrasp` reads the reference from the pre-grasp's
own frame on, targets and lag alike, as the residual arm does (`TaskTable.arm_frame`): the frames before it are
the hand's approach, which the numbers without it include.

    python scripts/arm_mount_lag.py --tasks pretrain14
    python scripts/arm_mount_lag.py --tasks pretrain14 --arm-controls gravity
    python scripts/arm_mount_lag.py --tasks pretrain14 --lead 10
    python scripts/arm_mount_lag.py --tasks pretrain14 --gain 10
    python scripts/arm_mount_lag.py --tasks pretrain14 --gain 10 --pace 2
    python scripts/arm_mount_lag.py --tasks pretrain14 --hold-pregrasp --no-skin-mass --servo-gain 100
"""

from __future__ import annotations

import argparse
import json

import mujoco
import numpy as np

from myodex_warp.files import atomic_write_text
from myodex_warp.sim.mount import SKIN_GEOM, MountCfg
from myodex_warp.sim.physics import PhysicsCfg
from myodex_warp.sim.robots import MYOHAND
from myodex_warp.sim.scene import load_task, myodm_spec
from myodex_warp.tasks import registry


def compile_light_mount(obj: str, cache: str | None = None) -> mujoco.MjModel:
  """The object's scene with the lighter mount described above (MyoSuite's is `load_task`'s model)."""
  spec = myodm_spec(obj, cache)
  spec.geom(SKIN_GEOM).mass = 0.0
  mount = next(b for b in spec.worldbody.bodies if any(j.name == "ARTx" for j in b.joints))
  for body in [mount, *mount.find_all(mujoco.mjtObj.mjOBJ_BODY)]:
    body.gravcomp = 1.0
  return spec.compile()


ARM_CONTROLS = ("reference", "gravity")
# MyoSuite 2.12.2's early end: the object 0.25 m from its target.
OBJECT_TEST = 0.25


def wrist_lag(
  task: registry.TaskSpec,
  light: bool,
  arm_controls: str = "reference",
  body: str = MYOHAND.palm_body,
  lead: int = 0,
  gain: float = 0.0,
  pace: float = 1.0,
  steps: int = 74,
  mount: MountCfg = MountCfg(),
  hold_pregrasp: bool = False,
) -> tuple[float, float, int | None]:
  """Mean and largest distance (m) of `body`'s COM (the lunate's by default) from its reference position over
  `steps` control steps, and the first step (1-based) at which it exceeds 0.25 m, the distance of MyoSuite's
  object test (None if it never does): a hand that far behind cannot keep the object within the test. `mount` is
  the environment's mount measured where `light` is False; `hold_pregrasp` reads no frame before the pre-grasp's."""
  scene = load_task(task, mount=mount)
  frames = scene.reference_qpos
  model = compile_light_mount(task.object) if light else scene.model
  wrist = model.body(body).id
  kp = model.actuator_gainprm[: MYOHAND.narm, 0]
  reference = mujoco.MjData(model)
  data = mujoco.MjData(model)
  data.qpos[:] = scene.qpos_init
  mujoco.mj_forward(model, data)
  lags = []

  first = scene.pregrasp_frame if hold_pregrasp else 0

  def frame_at(t: float) -> np.ndarray:
    # The reference at control step t when played `pace` times slower: frames interpolated in joint space.
    x = min(max(t / pace, first), len(frames) - 1)
    k = min(int(x), len(frames) - 2)
    return frames[k] + (x - k) * (frames[k + 1] - frames[k])

  for t in range(round(steps * pace)):
    frame = frame_at(t + 1)
    reference.qpos[:] = frame
    mujoco.mj_kinematics(model, reference)
    target = frame_at(t + 1 + lead)[: MYOHAND.narm]
    data.ctrl[: MYOHAND.narm] = target + gain * (target - data.qpos[: MYOHAND.narm])
    if arm_controls == "gravity":
      data.ctrl[: MYOHAND.narm] += (data.qfrc_bias[: MYOHAND.narm] - data.qfrc_gravcomp[: MYOHAND.narm]) / kp
    data.ctrl[MYOHAND.narm :] = 0.0
    for _ in range(PhysicsCfg().nsubstep):
      mujoco.mj_step(model, data)
    lags.append(float(np.linalg.norm(data.xipos[wrist] - reference.xipos[wrist])))
  beyond = next((t + 1 for t, lag in enumerate(lags) if lag > OBJECT_TEST), None)
  return float(np.mean(lags)), float(np.max(lags)), beyond


def main() -> None:
  parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
  parser.add_argument("--tasks", nargs="*", default=["pretrain14"])
  parser.add_argument("--arm-controls", choices=ARM_CONTROLS, default="reference")
  parser.add_argument("--body", default=MYOHAND.palm_body, help="the body whose lag is measured, e.g. radius (the forearm)")
  parser.add_argument("--lead", type=int, default=0, help="frames by which the arm's targets lead the reference")
  parser.add_argument("--gain", type=float, default=0.0, help="feedback gain K of the arm's controls, K (target - qpos) added")
  parser.add_argument("--pace", type=float, default=1.0, help="the reference played this many times slower (2: TCDM's pace)")
  parser.add_argument("--no-skin-mass", action="store_true", help="measure --env.mount.no-skin-mass in place of MyoSuite's mount")
  parser.add_argument("--servo-gain", type=float, default=1.0, help="measure --env.mount.servo-gain G in place of MyoSuite's mount")
  parser.add_argument("--hold-pregrasp", action="store_true", help="read the reference from the pre-grasp's frame on")
  parser.add_argument("--json", default="")
  args = parser.parse_args()
  mount = MountCfg(skin_mass=not args.no_skin_mass, servo_gain=args.servo_gain)
  # The first column's key: `myosuite` for MyoSuite's mount, as the earlier files have it, or the mount's name.
  first = "myosuite" if mount.is_myosuite else mount.describe()
  rows = {}
  print(f"{'task':22s} {mount.describe() + ' mean / max (cm), > 25 cm at step':>42s} {'light mount mean / max (cm), > 25 cm at step':>45s}")
  for task in registry.resolve(tuple(args.tasks)):
    (m0, x0, b0), (m1, x1, b1) = (
      wrist_lag(task, light, args.arm_controls, args.body, args.lead, args.gain, args.pace, mount=mount, hold_pregrasp=args.hold_pregrasp)
      for light in (False, True)
    )
    rows[task.name] = {first: [m0, x0], "light": [m1, x1], "beyond_25cm": {first: b0, "light": b1}}
    print(f"{task.name:22s} {100 * m0:23.1f} / {100 * x0:5.1f}, {b0 or '-':>5} {100 * m1:26.1f} / {100 * x1:5.1f}, {b1 or '-':>5}")
  if args.json:
    atomic_write_text(args.json, json.dumps(rows, indent=1))


if __name__ == "__main__":
  main()
