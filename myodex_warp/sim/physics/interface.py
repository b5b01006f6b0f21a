"""What every physics backend exposes: the batched state the task terms read, and its report of the buffers.

Every backend exposes the same torch tensors, so observation, reward, termination and reset terms are
written once:

  qpos           (nworld, nq)     joint positions
  qvel           (nworld, nv)     joint velocities
  act            (nworld, na)     actuator activations
  ctrl           (nworld, nu)     controls, written by the env before `step`
  actuator_force (nworld, nu)
  xipos          (nworld, nbody, 3)     body COM positions, consistent with qpos after `step`
  ximat          (nworld, nbody, 3, 3)  body inertial-frame orientations
  ten_length     (nworld, ntendon)      tendon lengths
  time           (nworld,)              simulation time

`step()` advances every world by `nsubstep` physics steps and refreshes the kinematics, so that `xipos` and
`ximat` describe the new qpos (MyoSuite computes its observation after an `mj_forward` of the new state).
`set_state(mask, qpos, qvel)` resets the selected worlds as `mj_resetData` followed by setting qpos and qvel.
`forward()` recomputes the kinematics of the current qpos, and `overflow()` reports (and clears) the most the
buffers were asked to hold since the last report.
"""

from __future__ import annotations

from dataclasses import dataclass, field

# The tensors every backend exposes (the module docstring), by their MuJoCo names.
TENSORS = ("qpos", "qvel", "act", "ctrl", "actuator_force", "xipos", "ximat", "ten_length", "time")


@dataclass
class Overflow:
  """The most the buffers were asked to hold over the physics steps since the last report, and whether any
  buffer overflowed meanwhile.

  Buffers are sized from these counts (docs/reliability.md). They are what the steps needed, beyond the buffers
  too where one overflowed. MuJoCo Warp's contacts and broadphase pairs share buffers of `nconmax × nworld`
  slots, so `ncon_max` and `ncollision_max` are totals over the worlds, while MuJoCo C reports its busiest
  world's contacts; constraint rows are per world on both backends.
  """

  ncon_max: int = 0
  """Contacts: MuJoCo Warp's total over all worlds in its busiest step, MuJoCo C's most in one world."""
  nefc_max: int = 0
  """Constraint rows of the busiest world."""
  ncollision_max: int = 0
  """MuJoCo Warp's broadphase pairs, the total over all worlds in its busiest step (0 on MuJoCo C)."""
  overflowed: bool = False
  messages: list[str] = field(default_factory=list)
  groups: dict[str, Overflow] = field(default_factory=dict)
  """A `GroupedPhysics`'s report of each group of worlds, by the group's name; empty for one model."""

  def counts(self) -> dict:
    """The counts as a JSON-ready dict, with each group's own under `groups` where the worlds step in groups."""
    out = {"ncon_max": self.ncon_max, "nefc_max": self.nefc_max, "ncollision_max": self.ncollision_max}
    if self.groups:
      out["groups"] = {name: {**group.counts(), "overflowed": group.overflowed} for name, group in self.groups.items()}
    return out
