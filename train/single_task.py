"""Single-task PPO expert from scratch (the paper's baseline), on `cup-drink1` unless `--env.tasks` says otherwise.

`--preset paper|gpu|cpu` picks the defaults (cpu); every field is a flag (`--env.tasks apple-lift`, `--resume latest`).
"""

from myodex_warp.training.config import parse_cli, run_script
from myodex_warp.training.runner import train


def main(argv: list[str] | None = None):
  return train(parse_cli(("cup-drink1",), "expert", argv, description=__doc__))


if __name__ == "__main__":
  run_script(main)
