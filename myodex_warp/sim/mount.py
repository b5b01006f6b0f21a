"""The MyoHand's arm mount as MyoSuite builds it, or lighter and stiffer, applied to a scene's MjSpec.

MyoSuite's table-top MyoHand hangs the arm on three slides and three hinges driven by position servos (kp 175 N/m
and 150 N·m/rad, joint damping 20), and the mount's subtree holds the hidden skin mesh of the whole body (geom
`body`, body `full_body`), 77.2 kg at the default density of its volume: the servos carry 81.9 kg and answer a
changed target in about 0.7 s, so the wrist trails the references by 9-37 cm whatever the arm's controls
(docs/training.md, "The arm mount carries the body"). `MountCfg` keeps that model by default and offers the two
changes that let the mount carry the hand where the controls say: the skin massless (a visual MyoSuite hides)
and the servos stiffer. Both are edits of the MjSpec before it compiles, so the compiler derives every mass,
inertia and inverse weight from them, for MuJoCo C's per-task models and MuJoCo Warp's mixed model alike. The
muscles' peak forces are written in the model, so no muscle changes with them.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import mujoco

from myodex_warp.errors import MyoDexError

SKIN_GEOM = "body"
"""The MyoHand scene's hidden skin mesh of the whole body."""


@dataclass(frozen=True)
class MountCfg:
  """The MyoHand's arm mount (MyoDM tasks; the Adroit tasks take the defaults)."""

  skin_mass: bool = True
  """The hidden skin mesh of the body keeps the 77.2 kg that MuJoCo gives its volume, as in MyoSuite 2.12.2;
  `--env.mount.no-skin-mass` makes it massless, leaving the mount 4.65 kg of arm and hand."""
  servo_gain: float = 1.0
  """The arm mount's six position servos' stiffness (kp) times this, and the six joints' damping times its square
  root, which keeps each servo's damping ratio; 1 is MyoSuite's."""

  def __post_init__(self):
    if not (math.isfinite(self.servo_gain) and self.servo_gain > 0.0):
      raise MyoDexError(f"mount.servo_gain is {self.servo_gain!r}; give a positive factor of the servos' stiffness (1: MyoSuite's)")

  @property
  def is_myosuite(self) -> bool:
    return self.skin_mass and self.servo_gain == 1.0

  def describe(self) -> str:
    """The mount in a few words, as results name it: `MyoSuite`, or what differs from it."""
    changes = ([] if self.skin_mass else ["massless skin"]) + ([] if self.servo_gain == 1.0 else [f"servos x{self.servo_gain:g}"])
    return ", ".join(changes) or "MyoSuite"


def check(cfg: MountCfg, family: str) -> None:
  """Raises MyoDexError for a changed mount on a task family without the MyoHand."""
  if family != "myodm" and not cfg.is_myosuite:
    raise MyoDexError(f"the mount options change the MyoHand's arm mount of the MyoDM tasks; the {family} tasks take the defaults (skin_mass True, servo_gain 1)")


def apply(spec: mujoco.MjSpec, cfg: MountCfg, narm: int) -> None:
  """Edits the MyoHand scene's `spec` in place for `cfg`; its first `narm` actuators are the mount's servos."""
  if not cfg.skin_mass:
    spec.geom(SKIN_GEOM).mass = 0.0
  if cfg.servo_gain != 1.0:
    for actuator in spec.actuators[:narm]:
      # A position servo's force is kp (ctrl - qpos) - kv qvel: gainprm[0] = kp, biasprm[1] = -kp.
      actuator.gainprm[0] *= cfg.servo_gain
      actuator.biasprm[1] *= cfg.servo_gain
      spec.joint(actuator.target).damping *= math.sqrt(cfg.servo_gain)
