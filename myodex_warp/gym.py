"""Registers every MyoDM task and split as a Gymnasium vector environment under the `myodex/` namespace.

  import gymnasium
  import myodex_warp.gym
  envs = gymnasium.make_vec("myodex/MyoHandAirplaneFly-v0", num_envs=4096, device="cuda")

Each task is registered under its MyoSuite id (`myodex/MyoHandCupDrink-v0`) and its paper name
(`myodex/cup-drink1`), each split under its name (`myodex/pretrain14`), from `myodex_warp.tasks.registry`. The
namespace keeps them apart from MyoSuite's own ids when both are installed. The environment is
`myodex_warp.envs.gymnasium.MyoDexVectorEnv`; importing this module loads neither torch nor the physics.
"""

from __future__ import annotations

import gymnasium

from myodex_warp.tasks import registry

NAMESPACE = "myodex"
EPISODE_LENGTH = 75
"""The spec's `max_episode_steps`: `EnvCfg.episode_length`, written out so that registering imports no torch."""
_ENTRY = "myodex_warp.envs.gymnasium"


def env_ids() -> tuple[str, ...]:
  """Every registered id: tasks by MyoSuite id and paper name, in registry order, then the splits."""
  names = [n for t in registry.all_tasks() for n in (t.id, t.name)] + list(registry.split_names())
  return tuple(f"{NAMESPACE}/{n}" for n in names)


for _id in env_ids():
  if _id not in gymnasium.registry:
    gymnasium.register(
      _id,
      entry_point=f"{_ENTRY}:refuse_single_env",
      vector_entry_point=f"{_ENTRY}:make_vec_env",
      max_episode_steps=EPISODE_LENGTH,
      kwargs={"task": _id.removeprefix(f"{NAMESPACE}/")},
    )
