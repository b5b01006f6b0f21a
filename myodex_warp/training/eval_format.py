"""The eval document that `myodex eval` writes, one per evaluated policy and noise level.

The writer defines the format and every analysis reads it (`myodex_warp.analysis.report.load_eval` checks it):

  {"format": "myodex-eval/1",
   "checkpoint": "runs/x/model_100.pt",   the evaluated checkpoint
   "kind": "finetune",                    expert | scratch | student | prior | finetune (see below)
   "label": "MyoDex-14",                  names the policy in reports and plots (non-empty)
   "samples": 51200000,                   environment samples the checkpoint was trained on
   "iterations": 12500,                   training iterations of the checkpoint
   "episodes": 10,                        evaluation episodes per task
   "noise_mm": 0.0,                       noise added to the observed object position at evaluation (Fig. A.6)
   "targets": "reachable",                EnvCfg.targets of the evaluation: reachable | myosuite (documents
                                          written before the option have none: their targets were MyoSuite's)
   "actions": {"arm": "absolute",         EnvCfg.actions, the action mapping the policy was trained and
               "arm_scale": 0.5},         evaluated with (absolute: MyoSuite's; optional, absent before it)
   "mount": {"skin_mass": true,           EnvCfg.mount, the MyoHand's arm mount the policy was trained and
             "servo_gain": 1.0},          evaluated with (these values: MyoSuite's; optional, absent before it)
   "tasks": {"cup-drink1": {
       "success": 0.83,                   S: fraction of steps with position error below 1 cm, in [0, 1]
       "error": 0.012,                    E: mean object position error, metres
       "orientation": 0.31,               O: mean object orientation error, radians
       "solved": true,                    S >= 0.8
       "lifted": 0.9,                     share of the episodes whose object rose to the lift-bonus height
                                          (2 cm above its rest) at least once (optional, absent before it)
       "episodes": 10,
       "samples_to_solve": 7700000,       optional: the samples of the run's earliest checkpoint scored in the
                                          same call with S >= 0.8 (`evaluate.mark_first_solved`); null if none
                                          up to this one; absent where a single checkpoint was scored
       "iterations_to_solve": 1880}},     optional: the same in training iterations
   "mean": {"success": 0.8, "error": 0.01, "orientation": 0.3,   means over the tasks
            "lifted": 0.9,                (optional, as the tasks' lifted)
            "solved": 1,                  the number of solved tasks
            "num_tasks": 1}}

Kinds: `expert` and `scratch` are single-task PPO from scratch; `student` is the behaviour-cloned student (or a
policy fine-tuned from it); `prior` is the multi-task policy itself; `finetune` is single-task PPO started from
a prior, whose `label` names the prior.
"""

from __future__ import annotations

from myodex_warp.mdp.metrics import SOLVED_SUCCESS
from myodex_warp.sim.scene import TARGETS

EVAL_FORMAT = "myodex-eval/1"
KINDS = ("expert", "scratch", "student", "prior", "finetune")

__all__ = ["EVAL_FORMAT", "KINDS", "SOLVED_SUCCESS", "TARGETS"]


def summary(doc: dict) -> str:
  """The eval document as the lines `myodex eval` prints: one a task (S, E in mm, O in rad, the share of episodes
  that lifted the object where the document has it, episodes), then the mean over the tasks with how many are
  solved."""
  name_width = max(len(name) for name in doc["tasks"])

  def row(name: str, m: dict, last: str) -> str:
    lifted = "" if m.get("lifted") is None else f"  lifted {m['lifted']:.2f}"
    return f"  {name:<{name_width}}  S {m['success']:.3f}  E {1000 * m['error']:6.1f} mm  O {m['orientation']:.3f} rad{lifted}  {last}"

  lines = [f"{doc['label']} ({doc['kind']}, {doc['samples']} samples, noise {doc['noise_mm']:g} mm):"]
  lines += [row(name, m, f"{m['episodes']} episodes" + (", solved" if m["solved"] else "")) for name, m in doc["tasks"].items()]
  mean = doc["mean"]
  lines.append(row("mean", mean, f"solved {mean['solved']}/{mean['num_tasks']}"))
  return "\n".join(lines)
