"""Fine-tune a prior on one held-out task: `--prior runs/<prior>/latest.pt --env.tasks apple-lift`.

Without `--prior` it starts from the prior that ships with the project (`assets/priors/pretrain14/`).

Writes `finetune.json` (first iteration with success >= 0.8, success at sample budgets) in the run directory.
`--preset paper|gpu|cpu` picks the defaults (cpu); every field is a flag.
"""

from myodex_warp.training.config import parse_cli, run_script
from myodex_warp.training.finetune import FinetuneCfg, finetune


def main(argv: list[str] | None = None):
  return finetune(parse_cli(("airplane-lift",), "finetune", argv, cfg_type=FinetuneCfg, description=__doc__))


if __name__ == "__main__":
  run_script(main)
