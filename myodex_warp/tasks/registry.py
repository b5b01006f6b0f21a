"""The MyoDM task registry, read from the data files in `tasks/`.

`tasks/myodm.json` lists the 90 track tasks of MyoSuite 2.12.2 in its registry order, each with its MyoSuite id
(`MyoHandCupDrink-v0`), the paper's name (the reference file's stem, `cup-drink1`), the object and the reference
file. `tasks/splits.json` names task sets (`pretrain14`, `heldout43`, `paper57`, `all90`). Either name of a task
is accepted wherever a task is asked for, and a split name stands for its tasks.
"""

from __future__ import annotations

import functools
import json
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path

from myodex_warp.errors import MyoDexError, unknown_value

TASKS_DIR = Path(__file__).resolve().parents[2] / "tasks"


@dataclass(frozen=True)
class TaskSpec:
  """One MyoDM track task."""

  id: str
  """MyoSuite's registered id, e.g. `MyoHandCupDrink-v0`."""
  name: str
  """The paper's name, the reference file's stem without `MyoHand_`, e.g. `cup-drink1`."""
  object: str
  """The ContactDB object, e.g. `cup`."""
  reference: str
  """The reference file name under `myosuite/envs/myo/myodm/data/`."""
  paper: bool
  """Whether the task is one of the paper's 57."""
  note: str = ""


@functools.cache
def _load() -> tuple[tuple[TaskSpec, ...], dict[str, tuple[str, ...]], dict[str, str]]:
  raw = json.loads((TASKS_DIR / "myodm.json").read_text())
  tasks = tuple(TaskSpec(**t) for t in raw["tasks"])
  splits_raw = json.loads((TASKS_DIR / "splits.json").read_text())
  splits = {k: tuple(v["tasks"]) for k, v in splits_raw.items()}
  descriptions = {k: v["description"] for k, v in splits_raw.items()}
  return tasks, splits, descriptions


def all_tasks() -> tuple[TaskSpec, ...]:
  """Every track task, in MyoSuite's registry order."""
  return _load()[0]


def split_names() -> tuple[str, ...]:
  return tuple(_load()[1])


def split_description(split: str) -> str:
  return _load()[2][_check_split(split)]


def _check_split(split: str) -> str:
  if split not in _load()[1]:
    raise unknown_value("split", split, split_names())
  return split


def get_task(name: str) -> TaskSpec:
  """Looks a task up by its paper name or its MyoSuite id."""
  for task in all_tasks():
    if name in (task.name, task.id):
      return task
  raise unknown_value("task", name, [t.name for t in all_tasks()])


def split(split: str) -> tuple[TaskSpec, ...]:
  """The tasks of a split, in the split's order."""
  return tuple(get_task(n) for n in _load()[1][_check_split(split)])


def splits_of(task: TaskSpec) -> tuple[str, ...]:
  return tuple(s for s, names in _load()[1].items() if task.name in names)


def resolve(names: str | Iterable[str]) -> tuple[TaskSpec, ...]:
  """Resolves task names, MyoSuite ids and split names (comma-separated or a list) to tasks, in order.

  A task named twice appears once.
  """
  if isinstance(names, str):
    names = [names]
  items = [part.strip() for n in names for part in n.split(",") if part.strip()]
  if not items:
    raise MyoDexError("no task given; name tasks (cup-drink1 or MyoHandCupDrink-v0) or a split " f"({', '.join(split_names())})")
  out: list[TaskSpec] = []
  for item in items:
    found: Sequence[TaskSpec] = split(item) if item in _load()[1] else (get_task(item),)
    out.extend(t for t in found if t not in out)
  return tuple(out)


def objects(tasks: Iterable[TaskSpec]) -> tuple[str, ...]:
  """The distinct objects of `tasks`, in first-seen order."""
  return tuple(dict.fromkeys(t.object for t in tasks))
