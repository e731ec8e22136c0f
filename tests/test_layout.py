"""The package's import graph, read from the source (function-local imports included): no cycle, and the layers
import one way: the library modules below ``study/``, ``study/`` below ``render`` and the command line ``sweep``."""

from __future__ import annotations

import ast
from pathlib import Path

PACKAGE = Path(__file__).resolve().parents[1] / "mjx_grasp"


def _graph() -> dict[str, set[str]]:
  modules = {}
  for path in PACKAGE.rglob("*.py"):
    parts = path.relative_to(PACKAGE.parent).with_suffix("").parts
    modules[".".join(parts[:-1] if parts[-1] == "__init__" else parts)] = path
  edges = {}
  for name, path in modules.items():
    out = set()
    for node in ast.walk(ast.parse(path.read_text())):
      if isinstance(node, ast.ImportFrom) and node.module and node.module.startswith("mjx_grasp"):
        for alias in node.names:
          sub = f"{node.module}.{alias.name}"
          out.add(sub if sub in modules else node.module)
      elif isinstance(node, ast.Import):
        out.update(a.name for a in node.names if a.name.startswith("mjx_grasp"))
    edges[name] = {m for m in out if m in modules and m not in (name, "mjx_grasp")}
  return edges


def test_no_import_cycle():
  edges = _graph()
  done, active = set(), []

  def visit(node):
    assert node not in active, "import cycle: " + " -> ".join(active[active.index(node):] + [node])
    if node in done:
      return
    active.append(node)
    for nxt in sorted(edges[node]):
      visit(nxt)
    active.pop()
    done.add(node)

  for node in sorted(edges):
    visit(node)


def test_layers_import_one_way():
  edges = _graph()
  assert "mjx_grasp.study.run" in edges and "mjx_grasp.sweep" in edges
  render = {name for name in edges if name == "mjx_grasp.render" or name.startswith("mjx_grasp.render.")}
  assert "mjx_grasp.render.cli" in render
  top = {"mjx_grasp.sweep"} | render
  for name, deps in edges.items():
    if name not in top:
      assert not deps & top, f"{name} imports {sorted(deps & top)}"
    if name not in top and not name.startswith("mjx_grasp.study"):
      study = sorted(d for d in deps if d.startswith("mjx_grasp.study"))
      assert not study, f"{name} (below study/) imports {study}"
  for name in sorted(render):
    assert "mjx_grasp.sweep" not in edges[name], f"{name} imports mjx_grasp.sweep"
