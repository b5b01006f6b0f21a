"""The peer check's worker: runs inside the peer venv (MuJoCo 3.6, MyoSuite 2.12.2), never imports myodex_warp.

  python peer_worker.py REQUEST.json

The request names a mode, the episodes to run and the files to read and write:

  {"mode": "myosuite" | "mujoco", "inputs": "in.npz", "outputs": "out.npz",
   "jobs": [{"id": "j0", "env_id": "MyoHandAirplaneFly-v0", "kwargs": {...}} | {"id": "j0", "xml": "/path/scene.xml"}, ...]}

`in.npz` holds, per job, `<id>/actions` (nstep, 45) for `myosuite` or `<id>/ctrl` (nstep, 45) and
`<id>/qpos_init` (nq,) for `mujoco`.

- `myosuite` steps MyoSuite's own `TrackEnv` (made from its gym registration id, `kwargs` passed to gym.make)
  from its reset under the actions and records, at the reset and after every step, the 142-value observation,
  the wrist-object distance and the object COM, and after every step each entry of `rwd_dict` and `done`:
  `<id>/obs` (nstep+1, 142), `<id>/base_error` (nstep+1,), `<id>/obj_com` (nstep+1, 3), `<id>/rwd/<key>`
  (nstep,), `<id>/done` (nstep,), and the env's reward weights `<id>/weights` (a JSON string). The episode goes
  on past a termination (the unwrapped env does not stop), so every step has a state to compare.
- `mujoco` compiles the XML with this MuJoCo, resets to `qpos_init`, and per control step writes `ctrl`, takes
  10 `mj_step`s and an `mj_forward` (MyoSuite reads its observation after one), recording `<id>/qpos`,
  `<id>/qvel`, `<id>/act`, `<id>/xipos`, `<id>/ximat` (nstep+1, ...), the reset state first.

Finally it writes `versions` (a JSON string) with the versions of MuJoCo, MyoSuite, NumPy and gymnasium.
"""

from __future__ import annotations

import json
import os
import sys
from importlib import metadata

import mujoco
import numpy as np

FRAME_SKIP = 10
"""Physics steps per control step (MyoSuite's TrackEnv frame_skip)."""


def run_myosuite(env_id: str, actions: np.ndarray, kwargs: dict) -> dict[str, np.ndarray]:
  import myosuite.envs.myo.myodm  # noqa: F401 (registers the MyoDM ids)
  from myosuite.utils import gym

  # The unwrapped TrackEnv: its own reset and step, without gym's time limit and checkers around them.
  env = gym.make(env_id, **kwargs).unwrapped
  obs = [np.asarray(env.reset()[0], dtype=np.float64)]
  base = [float(np.linalg.norm(env.obs_dict["base_error"]))]
  com = [np.array(env.obs_dict["curr_obj_com"], dtype=np.float64).reshape(3)]
  rwd: dict[str, list[float]] = {}
  done = []
  for a in actions:
    o, _, terminal, _, _ = env.step(a)
    obs.append(np.asarray(o, dtype=np.float64))
    base.append(float(np.linalg.norm(env.obs_dict["base_error"])))
    com.append(np.array(env.obs_dict["curr_obj_com"], dtype=np.float64).reshape(3))
    for key, value in env.rwd_dict.items():
      rwd.setdefault(key, []).append(float(np.asarray(value, dtype=np.float64).reshape(-1)[0]))
    done.append(bool(terminal))
  weights = {key: float(w) for key, w in env.rwd_keys_wt.items()}
  env.close()
  out = {"obs": np.stack(obs), "base_error": np.asarray(base), "obj_com": np.stack(com), "done": np.asarray(done)}
  out["weights"] = np.asarray(json.dumps(weights))
  out.update({f"rwd/{key}": np.asarray(values) for key, values in rwd.items()})
  return out


def run_mujoco(xml: str, qpos_init: np.ndarray, ctrl: np.ndarray) -> dict[str, np.ndarray]:
  model = mujoco.MjModel.from_xml_path(xml)
  data = mujoco.MjData(model)
  data.qpos[:] = qpos_init
  mujoco.mj_forward(model, data)
  states: dict[str, list[np.ndarray]] = {k: [] for k in ("qpos", "qvel", "act", "xipos", "ximat")}

  def record() -> None:
    for key, value in states.items():
      value.append(np.array(getattr(data, key)))

  record()
  for c in ctrl:
    data.ctrl[:] = c
    for _ in range(FRAME_SKIP):
      mujoco.mj_step(model, data)
    mujoco.mj_forward(model, data)
    record()
  return {key: np.stack(value) for key, value in states.items()}


def versions() -> dict[str, str]:
  out = {"python": sys.version.split()[0]}
  for name in ("mujoco", "myosuite", "numpy", "gymnasium"):
    try:
      out[name] = metadata.version(name)
    except metadata.PackageNotFoundError:
      out[name] = "absent"
  return out


def main(path: str) -> None:
  request = json.loads(open(path).read())
  inputs = np.load(request["inputs"])
  results: dict[str, np.ndarray] = {}
  for job in request["jobs"]:
    key = job["id"]
    if request["mode"] == "myosuite":
      out = run_myosuite(job["env_id"], inputs[f"{key}/actions"], job.get("kwargs", {}))
    elif request["mode"] == "mujoco":
      out = run_mujoco(job["xml"], inputs[f"{key}/qpos_init"], inputs[f"{key}/ctrl"])
    else:
      raise SystemExit(f"unknown mode {request['mode']!r}; accepted: myosuite, mujoco")
    results.update({f"{key}/{name}": value for name, value in out.items()})
  results["versions"] = np.asarray(json.dumps(versions()))
  # Written beside the destination and renamed, so a killed worker never leaves a partial file behind.
  tmp = request["outputs"] + ".tmp.npz"
  np.savez(tmp, **results)
  os.replace(tmp, request["outputs"])


if __name__ == "__main__":
  main(sys.argv[1])
