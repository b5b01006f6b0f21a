"""The package's layers: every import, at module level or inside a function, points down or stays in its package.

The order is written once, here; docs/architecture.md draws it. A module may import from its own package and from
any lower layer. Packages of one layer (analysis, export, bench) are peers and import nothing from each other, so
that each of them can change without the others. Across all modules the imports form no circle.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parent.parent / "myodex_warp"

# Lowest first. The top-level modules `errors`, `files` and `figures` serve every layer.
LAYERS = (
  ("errors", "files", "figures"),
  ("distributed",),
  ("tasks",),
  ("sim",),
  ("mdp",),
  ("envs",),
  ("training",),
  ("analysis", "export", "bench"),
  ("cli", "gym"),
  ("__main__",),
)
LAYER_OF = {unit: depth for depth, units in enumerate(LAYERS) for unit in units}


def module_name(path: Path) -> str:
  parts = path.relative_to(PACKAGE.parent).with_suffix("").parts
  return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def imported_modules(path: Path, modules: set[str]) -> set[str]:
  """The package's modules that `path` imports anywhere in its body (`from x import y` counts `x.y` if a module)."""
  name = module_name(path)
  package = name if path.name == "__init__.py" else name.rpartition(".")[0]
  found = set()
  for node in ast.walk(ast.parse(path.read_text(), str(path))):
    if isinstance(node, ast.Import):
      targets = [alias.name for alias in node.names]
    elif isinstance(node, ast.ImportFrom):
      base = node.module or ""
      if node.level:
        base = ".".join([*package.split(".")[: len(package.split(".")) - node.level + 1], *([base] if base else [])])
      targets = [base, *(f"{base}.{alias.name}" for alias in node.names)]
    else:
      continue
    found.update(target for target in targets if target in modules)
  return found - {name}


def unit_of(module: str) -> str:
  """The layer unit of `myodex_warp.<unit>...`: its subpackage, or the top-level module itself."""
  return module.split(".")[1]


def import_graph() -> dict[str, set[str]]:
  paths = {module_name(path): path for path in PACKAGE.rglob("*.py")}
  modules = set(paths) - {"myodex_warp"}
  return {name: imported_modules(path, modules) for name, path in paths.items() if name in modules}


GRAPH = import_graph()


def test_every_module_has_a_layer():
  assert {unit_of(module) for module in GRAPH} <= set(LAYER_OF), "add the new package to LAYERS"


@pytest.mark.parametrize("module", sorted(GRAPH))
def test_imports_point_down(module):
  unit = unit_of(module)
  wrong = [
    target for target in sorted(GRAPH[module]) if unit_of(target) != unit and LAYER_OF[unit_of(target)] >= LAYER_OF[unit]
  ]
  assert not wrong, f"{module} (layer {LAYER_OF[unit]}) imports {wrong}, which are not below it"


def test_no_import_circle():
  # Depth-first search over the module graph; a module met again while still on the path closes a circle.
  state: dict[str, str] = {}
  path: list[str] = []

  def visit(module: str) -> None:
    state[module] = "open"
    path.append(module)
    for target in sorted(GRAPH[module]):
      if state.get(target) == "open":
        circle = path[path.index(target) :] + [target]
        pytest.fail("import circle: " + " -> ".join(circle))
      if target not in state:
        visit(target)
    path.pop()
    state[module] = "done"

  for module in sorted(GRAPH):
    if module not in state:
      visit(module)


def test_graph_sees_imports_inside_functions():
  # The graph is only worth its asserts if it holds the imports a function makes when it runs.
  assert "myodex_warp.training.runner" in GRAPH["myodex_warp.analysis.synergy"]
