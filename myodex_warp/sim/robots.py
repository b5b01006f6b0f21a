"""The robots a task family's scenes hold, as small descriptions the scene, the physics and the task terms read.

A task names its robot (`TaskSpec.robot`, from its family file in `tasks/`); everything that differs between
robots is here rather than a branch in each module:

  myohand   MyoSuite 2.12.2's MyoHand (39 muscles) on a 6-DoF arm mount, MyoDM's scenes (`sim/scene.py`)
  adroit    the 24-DoF Adroit hand on a 6-DoF arm mount with 30 position servos, TCDM's scenes (`sim/adroit.py`)

Both keep the robot's joints first in qpos and qvel (the arm mount's six, then the hand's) and the object's
six joints (three slides, three hinges) after them, and the arm mount's six position actuators first in ctrl.
"""

from __future__ import annotations

from dataclasses import dataclass

from myodex_warp.errors import unknown_value

CONTROLS = ("myosuite", "ctrlrange")


@dataclass(frozen=True)
class Robot:
  """What the scene, the physics and the task terms need to know of a robot."""

  name: str
  nrobot: int
  """The robot's joints and degrees of freedom, first in qpos and qvel (the arm mount's `narm` first)."""
  narm: int
  """The arm mount's joints and position actuators, first in qpos and ctrl."""
  nu: int
  """Actuators, one action each."""
  palm_body: str
  """The body the palm terms measure the object from (`hand_obj_dist`: MyoSuite's proximity reward and its
  hand termination)."""
  control: str
  """How actions in [-1, 1] become controls (`mdp/actions.py`, CONTROLS): `myosuite` (MyoSuite's: a sigmoid for
  the muscles, the raw value for the arm's position actuators) or `ctrlrange` (TCDM's: mid + a × half of each
  actuator's ctrlrange)."""
  bias_compensation: bool
  """Whether the robot's degrees of freedom get `qfrc_applied = qfrc_bias` at the start of every control step,
  held for its physics steps: TCDM's compensation of the hand's gravity and Coriolis forces (`sim/physics`)."""
  point_bodies: tuple[str, ...] = ()
  """Bodies whose COMs the step context holds (`hand_points`): what the `hand_points` observation shows and the
  `fingertips_to_object` reward term measures from the object."""


MYOHAND = Robot(
  name="myohand",
  nrobot=29,
  narm=6,
  nu=45,
  palm_body="lunate",
  control="myosuite",
  bias_compensation=False,
  # The distal phalanges of the thumb and the four fingers.
  point_bodies=("distal_thumb", "distph2", "distph3", "distph4", "distph5"),
)

ADROIT = Robot(
  name="adroit",
  nrobot=30,
  narm=6,
  nu=30,
  palm_body="adroit/palm",
  control="ctrlrange",
  bias_compensation=True,
  # TCDM's robot_config.yaml: the wrist and three points on each finger, whose poses its state holds.
  point_bodies=tuple(
    f"adroit/{b}_point"
    for b in ("wrist", "ffknuckle", "ffmiddle", "ffdistal", "mfknuckle", "mfmiddle", "mfdistal", "lfknuckle", "lfmiddle", "lfdistal")
    + ("rfknuckle", "rfmiddle", "rfdistal", "thknuckle", "thmiddle", "thdistal")
  ),
)

ROBOTS = {robot.name: robot for robot in (MYOHAND, ADROIT)}


def get_robot(name: str) -> Robot:
  if name not in ROBOTS:
    raise unknown_value("robot", name, ROBOTS)
  return ROBOTS[name]
