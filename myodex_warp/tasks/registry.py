"""The task registry, read from the data files in `tasks/`: one file per task family, and the splits.

A family file names its family and the robot its scenes hold, and lists its tasks:

- `tasks/myodm.json` (family `myodm`, robot `myohand`): the 90 track tasks of MyoSuite 2.12.2 in its registry
  order, each with its MyoSuite id (`MyoHandCupDrink-v0`), the paper's name (the reference file's stem,
  `cup-drink1`), the object and the reference file;
- `tasks/adroit.json` (family `adroit`, robot `adroit`): TCDM's 43 tasks of the Adroit hand, named
  `adroit/<TCDM's name>` (`adroit/airplane-fly1`), with the trajectory file under `assets/tcdm/trajectories/`.

`tasks/splits.json` names task sets (`pretrain14`, `heldout43`, `paper57`, `all90`; `adroit_pretrain14`,
`adroit_unseen`, `adroit43`), each of one family. Either name of a task is accepted wherever a task is asked for,
and a split name stands for its tasks. The listings (`all_tasks`, `split_names`) are per family, MyoDM's by
default; lookups search every family.
"""

from __future__ import annotations

import functools
import json
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path

from myodex_warp.errors import MyoDexError, listing, unknown_value

TASKS_DIR = Path(__file__).resolve().parents[2] / "tasks"
FAMILY_FILES = ("myodm.json", "adroit.json")
"""The family files, in the order their tasks are searched and listed."""


@dataclass(frozen=True)
class TaskSpec:
  """One object-trajectory task."""

  id: str
  """MyoSuite's registered id, e.g. `MyoHandCupDrink-v0`; an Adroit task's is its name."""
  name: str
  """The paper's name, the reference file's stem without `MyoHand_`, e.g. `cup-drink1`; an Adroit task's is
  TCDM's under `adroit/`, e.g. `adroit/airplane-fly1`."""
  object: str
  """The object model, e.g. `cup` (ContactDB's, in MyoSuite's object_sim and TCDM's objects)."""
  reference: str
  """The reference file name: under `myosuite/envs/myo/myodm/data/` (MyoDM), `assets/tcdm/trajectories/` (Adroit)."""
  paper: bool
  """Whether the paper uses the task: one of its 57 MyoDM tasks, or one of TCDM's Adroit tasks (§6.5)."""
  note: str = ""
  family: str = "myodm"
  """The task family (its file in `tasks/`), which defines the task's terms."""
  robot: str = "myohand"
  """The robot the family's scenes hold (`myodex_warp.sim.robots`)."""


@dataclass(frozen=True)
class _Registry:
  tasks: dict[str, tuple[TaskSpec, ...]]
  """Each family's tasks, in its file's order."""
  splits: dict[str, tuple[str, ...]]
  descriptions: dict[str, str]
  split_family: dict[str, str]


@functools.cache
def _load() -> _Registry:
  tasks = {}
  for filename in FAMILY_FILES:
    raw = json.loads((TASKS_DIR / filename).read_text())
    tasks[raw["family"]] = tuple(TaskSpec(**t, family=raw["family"], robot=raw["robot"]) for t in raw["tasks"])
  family_of_name = {t.name: t.family for family in tasks.values() for t in family}
  splits_raw = json.loads((TASKS_DIR / "splits.json").read_text())
  splits = {k: tuple(v["tasks"]) for k, v in splits_raw.items()}
  descriptions = {k: v["description"] for k, v in splits_raw.items()}
  split_family = {k: family_of_name[names[0]] for k, names in splits.items()}
  return _Registry(tasks=tasks, splits=splits, descriptions=descriptions, split_family=split_family)


def families() -> tuple[str, ...]:
  """The task families, in the order of FAMILY_FILES."""
  return tuple(_load().tasks)


def all_tasks(family: str = "myodm") -> tuple[TaskSpec, ...]:
  """Every task of `family` in its file's order; by default MyoDM's 90 track tasks, in MyoSuite's registry order."""
  if family not in _load().tasks:
    raise unknown_value("task family", family, families())
  return _load().tasks[family]


def split_names(family: str = "myodm") -> tuple[str, ...]:
  """The splits of `family` (MyoDM's by default), in the order of `tasks/splits.json`."""
  return tuple(s for s, f in _load().split_family.items() if f == family)


def split_description(split: str) -> str:
  return _load().descriptions[_check_split(split)]


def _unknown(kind: str, value: str, names_of: dict[str, list[str]]) -> MyoDexError:
  """The error for an unknown task or split: the accepted names of MyoDM first, then those of the other families."""
  others = "".join(f"; {family}: {listing(names)}" for family, names in names_of.items() if family != "myodm")
  return MyoDexError(f"{unknown_value(kind, value, names_of['myodm'])}{others}")


def _check_split(split: str) -> str:
  if split not in _load().splits:
    raise _unknown("split", split, {f: list(split_names(f)) for f in families()})
  return split


def get_task(name: str) -> TaskSpec:
  """Looks a task up by its name or its MyoSuite id, in every family."""
  for family in families():
    for task in all_tasks(family):
      if name in (task.name, task.id):
        return task
  raise _unknown("task", name, {f: [t.name for t in all_tasks(f)] for f in families()})


def split(split: str) -> tuple[TaskSpec, ...]:
  """The tasks of a split, in the split's order."""
  return tuple(get_task(n) for n in _load().splits[_check_split(split)])


def splits_of(task: TaskSpec) -> tuple[str, ...]:
  return tuple(s for s, names in _load().splits.items() if task.name in names)


def resolve(names: str | Iterable[str]) -> tuple[TaskSpec, ...]:
  """Resolves task names, MyoSuite ids and split names (comma-separated or a list) to tasks, in order.

  A task named twice appears once.
  """
  if isinstance(names, str):
    names = [names]
  items = [part.strip() for n in names for part in n.split(",") if part.strip()]
  if not items:
    raise MyoDexError("no task given; name tasks (cup-drink1 or MyoHandCupDrink-v0) or a split " f"({', '.join(_load().splits)})")
  out: list[TaskSpec] = []
  for item in items:
    found: Sequence[TaskSpec] = split(item) if item in _load().splits else (get_task(item),)
    out.extend(t for t in found if t not in out)
  return tuple(out)


def family_of(tasks: Iterable[TaskSpec]) -> str:
  """The one family of `tasks`; a MyoDexError names the families when they are several (a batch holds one robot)."""
  found = {}
  for task in tasks:
    found.setdefault(task.family, task.name)
  if len(found) != 1:
    named = ", ".join(f"{name} ({family})" for family, name in found.items())
    raise MyoDexError(f"the tasks are of {len(found)} families ({named}); a batch holds the tasks of one family and its robot")
  return next(iter(found))


def objects(tasks: Iterable[TaskSpec]) -> tuple[str, ...]:
  """The distinct objects of `tasks`, in first-seen order."""
  return tuple(dict.fromkeys(t.object for t in tasks))
