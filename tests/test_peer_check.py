"""The peer check (`myodex peer-check`): its comparison logic on synthetic traces, and (slow, in the peer venv)
MyoSuite 2.12.2's own TrackEnv against the env on one task, passing as the env is and failing for each of three
deliberate defects."""

import math

import numpy as np
import pytest
import torch

from myodex_warp.bench import peer_check as pc
from myodex_warp.errors import MyoDexError

NSTEP = 20
LIFT_Z = 0.1


def synthetic_trace(rng: np.random.Generator) -> dict[str, np.ndarray]:
  """A trace with MyoSuite's shapes: the object 5 cm below the lift height and 10 cm from target and wrist."""
  obs = rng.normal(size=(NSTEP + 1, 142))
  obs[:, 99] = 0.0
  obs[:, 100:103] = [0.1, 0.0, 0.0]
  trace = {"obs": obs, "hand_obj_dist": np.full(NSTEP + 1, 0.1), "obj_z": np.full(NSTEP + 1, LIFT_Z - 0.05)}
  for q in ("rwd/object", "rwd/pose", "rwd/dense"):
    trace[q] = rng.uniform(size=NSTEP)
  for q in pc.BINARY:
    trace[q] = np.zeros(NSTEP)
  return trace


def drift_tolerance(scale: float) -> pc.Tolerance:
  """An envelope that grows tenfold over the episode, as the measured MuJoCo 3.6-vs-4.0 drift does."""
  grow = scale * np.geomspace(1.0, 10.0, NSTEP + 1)
  grow[0] = 0.0
  return pc.Tolerance(envelope={q: grow for q in pc.CONTINUOUS}, margin=3.0)


def drifted(trace: dict[str, np.ndarray], tol: pc.Tolerance, rng: np.random.Generator) -> dict[str, np.ndarray]:
  """A copy of `trace` moved by version-level drift: each value by at most the envelope at its step."""
  out = {k: v.copy() for k, v in trace.items()}
  env = tol.envelope["obs/qpos"]
  out["obs"] += rng.uniform(-1, 1, out["obs"].shape) * env[:, None]
  for q in ("rwd/object", "rwd/pose", "rwd/dense"):
    out[q] += rng.uniform(-1, 1, NSTEP) * env[1:]
  out["hand_obj_dist"] += rng.uniform(-1, 1, NSTEP + 1) * env
  return out


@pytest.fixture
def traces():
  rng = np.random.default_rng(3)
  tol = drift_tolerance(1e-3)
  reference = synthetic_trace(rng)
  return reference, drifted(reference, tol, rng), tol


def test_version_level_drift_passes(traces):
  reference, candidate, tol = traces
  result = pc.compare(reference, candidate, tol, LIFT_Z)
  assert result.mismatches == []
  # Drift of at most the envelope is at most 1/margin of the tolerance (the floor adds a little room).
  assert 0.2 < result.worst["obs/qvel"]["ratio"] <= 1 / 3


def test_a_planted_mismatch_is_named_with_its_step_quantity_and_excess(traces):
  reference, candidate, tol = traces
  # Step 7 of the act block: the envelope there is 1e-3 * 10**(7/20), the tolerance 3 times that plus 1e-5.
  limit = 3 * 1e-3 * 10 ** (7 / NSTEP) + 1e-5
  candidate["obs"][7, 120] = reference["obs"][7, 120] + limit + 0.004
  result = pc.compare(reference, candidate, tol, LIFT_Z)
  assert [(m["quantity"], m["step"]) for m in result.mismatches] == [("obs/act", 7)]
  assert result.mismatches[0]["tolerance"] == pytest.approx(limit, rel=1e-9)
  assert result.mismatches[0]["excess"] == pytest.approx(0.004, abs=1e-3 * 10 ** (7 / NSTEP))


def test_a_difference_at_the_reset_state_has_only_the_floor():
  # The envelope is zero at the reset (both sides start from the same pre-grasp), so 2e-5 fails there.
  rng = np.random.default_rng(0)
  reference = synthetic_trace(rng)
  candidate = {k: v.copy() for k, v in reference.items()}
  candidate["obs"][0, 101] += 2e-5
  result = pc.compare(reference, candidate, drift_tolerance(1e-3), LIFT_Z)
  assert [(m["quantity"], m["step"]) for m in result.mismatches] == [("obs/obj_err", 0)]


def test_a_reward_weight_change_is_caught(traces):
  reference, candidate, tol = traces
  candidate["rwd/object"] = candidate["rwd/object"] * 1.1
  quantities = {m["quantity"] for m in pc.compare(reference, candidate, tol, LIFT_Z).mismatches}
  assert quantities == {"rwd/object"}


def test_a_binary_flip_passes_only_at_its_threshold(traces):
  reference, candidate, tol = traces
  # The bonus differs at step 5 while the object is 5 cm below the lift height: a real mismatch.
  candidate["rwd/bonus"][4] = 1.0
  result = pc.compare(reference, candidate, tol, LIFT_Z)
  assert [(m["quantity"], m["step"], m["myosuite"], m["env"]) for m in result.mismatches] == [("rwd/bonus", 5, 0.0, 1.0)]
  # With the object within tolerance of the lift height at that state, the versions could disagree too.
  candidate["obj_z"][5] = LIFT_Z + 0.5 * tol.at("obs/obj_err", 5)
  result = pc.compare(reference, candidate, tol, LIFT_Z)
  assert result.mismatches == [] and result.worst["rwd/bonus"]["differing_steps"] == [5]
  # Termination: MyoSuite's done at step 9 with the wrist 0.1 m from the object is a mismatch ...
  reference["done"][8], reference["rwd/penalty"][8] = 1.0, -2.0
  assert {m["quantity"] for m in pc.compare(reference, candidate, tol, LIFT_Z).mismatches} == {"done", "rwd/penalty"}
  # ... but not with the wrist-object distance at the 0.25 m threshold.
  reference["hand_obj_dist"][9] = candidate["hand_obj_dist"][9] = 0.25 + 0.5 * tol.at("hand_obj_dist", 9)
  assert pc.compare(reference, candidate, tol, LIFT_Z).mismatches == []


def test_envelope_is_the_running_maximum_over_episodes():
  a = {q: np.array([0.0, 2.0, 1.0, 1.0]) for q in pc.CONTINUOUS}
  b = {q: np.array([0.0, 1.0, 1.0, 3.0]) for q in pc.CONTINUOUS}
  np.testing.assert_array_equal(pc.envelope([a, b])["obs/qpos"], [0.0, 2.0, 2.0, 3.0])
  tol = pc.Tolerance(envelope=pc.envelope([a, b]), margin=2.0)
  assert tol.at("obs/qvel", 2) == 2 * 2.0 + 1e-4
  assert tol.at("obs/act", 99) == 2 * 3.0 + 1e-5


def test_differences_read_each_observation_block():
  rng = np.random.default_rng(1)
  a = synthetic_trace(rng)
  blocks = ((0, "obs/qpos"), (40, "obs/qvel"), (98, "obs/hand_err"), (99, "obs/placeholder"), (102, "obs/obj_err"), (141, "obs/act"))
  for index, quantity in blocks:
    b = {k: v.copy() for k, v in a.items()}
    b["obs"][3, index] += 0.5
    d = pc.differences(a, b)
    assert [q for q in pc.CONTINUOUS if d[q].max() > 0] == [quantity] and d[quantity][3] == 0.5


def test_controls_are_myosuites_sigmoid_for_the_muscles():
  from myodex_warp.sim.scene import load_task

  model = load_task("airplane-fly1").model
  actions = np.array([[0.0] * 45, [1.0] * 45, [-2.0] * 45])
  ctrl = pc.controls(model, actions)
  # Actions clip to [-1, 1]: 1/(1 + exp(-5 (a - 0.5))) at a = 0, 1 and -1.
  muscle = np.array([1 / (1 + math.exp(2.5)), 1 / (1 + math.exp(-2.5)), 1 / (1 + math.exp(7.5))])
  np.testing.assert_allclose(ctrl[:, 6:], muscle[:, None] * np.ones(39))
  np.testing.assert_array_equal(ctrl[:, :6], [[0.0] * 6, [1.0] * 6, [-1.0] * 6])


def test_peer_rewards_use_myosuites_names():
  weighted = {"object_tracking": 0.3, "hand_object_proximity": 0.2, "lift_bonus": 1.0, "termination": -2.0}
  terms = {k: torch.tensor([v]) for k, v in weighted.items()}
  out = pc._peer_rewards(torch.tensor([-0.5]), terms)
  expected = {"rwd/object": 0.5, "rwd/bonus": 1.0, "rwd/penalty": -2.0, "rwd/pose": 0.0, "rwd/dense": 0.5}
  assert {k: round(float(v), 6) for k, v in out.items()} == expected


def test_a_tolerance_file_of_another_format_is_refused(tmp_path):
  path = tmp_path / "t.json"
  path.write_text('{"format": "something-else"}')
  with pytest.raises(MyoDexError, match="not a peer tolerance file"):
    pc.Tolerance.load(path, 3.0)


def test_the_shipped_envelope_covers_every_quantity_and_step():
  tol = pc.Tolerance.load(pc.TOLERANCE_PATH, 3.0)
  for q in pc.CONTINUOUS:
    env = tol.envelope[q]
    assert len(env) == 76 and env[0] == 0.0 and np.all(np.diff(env) >= 0)
  # Activation dynamics do not depend on the MuJoCo version: act agrees to the last bit.
  assert tol.envelope["obs/act"].max() == 0.0


# End to end, in the peer venv ---------------------------------------------------------------------------------

TASK = "spheremedium-lift"
SEEDS = (0,)


@pytest.fixture(scope="module")
def peer():
  from myodex_warp.bench import peer_venv
  from myodex_warp.sim.scene import load_task
  from myodex_warp.tasks import registry

  try:
    python = peer_venv.ensure_venv()
  except MyoDexError as e:
    pytest.skip(f"the peer venv cannot be built here: {e}")
  task = registry.get_task(TASK)
  scene = load_task(task)
  actions = np.stack([pc.action_sequence(s, 75) for s in SEEDS])
  ctrl = [pc.controls(scene.model, a) for a in actions]
  # Raw states, scored in each test under its own reward weights.
  job = [{"id": "s", "xml": str(pc.scene_path(task.object))}]
  states = [pc.peer_venv.run_worker(python, "mujoco", job, {"s/ctrl": c, "s/qpos_init": scene.qpos_init}) for c in ctrl]
  return {
    "python": python,
    "scene": scene,
    "myosuite": pc.myosuite_traces(python, task, actions),
    "plain_states": [{k: out[f"s/{k}"] for k in ("qpos", "qvel", "act", "xipos", "ximat")} for out in states],
    "actions": actions,
  }


def mismatches(peer, targets: str = "myosuite") -> set[tuple[str, str, int]]:
  """(comparison, quantity, first step) of each mismatch of the env and of the same-version comparison."""
  tol = pc.Tolerance.load(pc.TOLERANCE_PATH, 3.0)
  lift_z = peer["scene"].lift_z
  ours = pc.env_traces(TASK, peer["actions"], targets, None)
  plain = [pc.trace_from_states(peer["scene"], s) for s in peer["plain_states"]]
  out = set()
  for a, b, c in zip(peer["myosuite"], ours, plain):
    out |= {("env", m["quantity"], m["step"]) for m in pc.compare(a, b, tol, lift_z).mismatches}
    out |= {("same-version", m["quantity"], m["step"]) for m in pc.compare(a, c, pc.SAME_VERSION, lift_z).mismatches}
  return out


@pytest.mark.slow
def test_myosuite_agrees_with_the_env_and_catches_three_defects(peer, monkeypatch):
  """20-45 s on two cores (building the venv, where it is missing, adds 60-90 s)."""
  from myodex_warp.envs.config import EnvCfg
  from myodex_warp.mdp import actions, rewards

  assert mismatches(peer) == set()
  # targets="reachable": the object error is off from the reset state on.
  assert ("env", "obs/obj_err", 0) in mismatches(peer, targets="reachable")
  # The old muscle mapping (the raw action clamped to [0, 1]): the activations differ after the first step.
  with monkeypatch.context() as m:
    m.setattr(actions, "actions_to_ctrl", lambda a, muscle: torch.where(muscle, a.clamp(0.0, 1.0), a.clamp(-1.0, 1.0)))
    assert ("env", "obs/act", 1) in mismatches(peer)
  # The hand-object term's weight 5 % too large in the defaults: under MyoSuite's targets the object terms are
  # about 0.005 at these states, below the version drift of larger ones, but the same-version comparison sees it.
  with monkeypatch.context() as m:
    weights = rewards.RewardCfg().weights | {"hand_object_proximity": 1.05}
    m.setattr(pc, "RewardCfg", lambda: rewards.RewardCfg(weights=weights))
    m.setattr(pc, "EnvCfg", lambda **kw: EnvCfg(**kw, rewards=rewards.RewardCfg(weights=weights)))
    assert ("same-version", "rwd/object", 1) in mismatches(peer)


def test_bad_arguments_are_refused_before_the_venv_is_built(capsys, tmp_path):
  from myodex_warp.cli import main

  assert main(["peer-check", "--targets", "nope", "--cache-dir", str(tmp_path)]) == 2
  assert "unknown targets 'nope'; accepted: myosuite, reachable" in capsys.readouterr().err
  assert main(["peer-check", "--tasks", "nope", "--cache-dir", str(tmp_path)]) == 2
  assert "unknown task 'nope'" in capsys.readouterr().err
  assert not list(tmp_path.iterdir())
