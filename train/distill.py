"""Behaviour-cloning student of single-task experts: `--experts runs/a/latest.pt runs/b/latest.pt`.

Writes `<out>/student.pt` (loadable by evaluation) and `<out>/distill.json` (imitation loss per epoch).
"""

import tyro

from myodex_warp.training.config import run_script
from myodex_warp.training.distill import DistillCfg, distill


def main(argv: list[str] | None = None):
  return distill(tyro.cli(DistillCfg, args=argv, description=__doc__))


if __name__ == "__main__":
  run_script(main)
