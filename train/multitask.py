"""Multi-task PPO prior (MyoDex): one policy over the `pretrain14` tasks.

`python train/multitask.py --device cpu` is the main job (the `cpu` preset, about 8 minutes on 2 cores);
`--preset paper|gpu|cpu` picks the defaults and every field is a flag (`--env.num-envs 4096`, `--resume latest`).
`--prior runs/student/student.pt` starts from a checkpoint's weights, a student distilled from the experts, say.
"""

from myodex_warp.training.config import parse_cli, run_script
from myodex_warp.training.multitask import MultitaskCfg, train_multitask


def main(argv: list[str] | None = None):
  return train_multitask(parse_cli(("pretrain14",), "prior", argv, cfg_type=MultitaskCfg, description=__doc__))


if __name__ == "__main__":
  run_script(main)
