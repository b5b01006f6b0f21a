"""Many single-task PPO learners side by side in one process: `--learners apple-lift apple-lift=runs/prior/latest.pt`.

Each learner is `<task>` (from scratch) or `<task>=<prior checkpoint>` (fine-tuned from the prior); a split name
gives one learner per task. `--env.num-envs` is each learner's worlds. Writes `<log_root>/<run_name>/<kind>_<task>/`,
one single-task run directory per learner (docs/learners.md); `--resume <group directory>` continues them all.
`--preset paper|gpu|cpu` picks the defaults (cpu); every field is a flag.
"""

from myodex_warp.training.config import parse_cli, run_script
from myodex_warp.training.learners import LearnersCfg, train_learners


def main(argv: list[str] | None = None):
  return train_learners(parse_cli(("cup-drink1",), "learners", argv, cfg_type=LearnersCfg, description=__doc__))


if __name__ == "__main__":
  run_script(main)
