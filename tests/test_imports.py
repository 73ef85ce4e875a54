"""The package's import graph: no module imports one that imports it back (function-level imports counted)."""

from __future__ import annotations

import ast
from pathlib import Path

PACKAGE = Path(__file__).resolve().parent.parent / "sats_jax"


def import_graph(root: Path = PACKAGE) -> dict[str, set[str]]:
  """Module -> the package modules it imports anywhere in its body (``from pkg import sub``: the submodule)."""
  files = {}
  for path in root.rglob("*.py"):
    parts = ("sats_jax",) + path.relative_to(root).with_suffix("").parts
    files[".".join(parts[:-1] if parts[-1] == "__init__" else parts)] = path
  graph = {}
  for name, path in files.items():
    deps = set()
    for node in ast.walk(ast.parse(path.read_text())):
      if isinstance(node, ast.Import):
        deps.update(a.name for a in node.names)
      elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
        subs = [f"{node.module}.{a.name}" for a in node.names if f"{node.module}.{a.name}" in files]
        deps.update(subs or [node.module])
    graph[name] = {d for d in deps if d in files and d != name}
  return graph


def cycles(graph: dict[str, set[str]]) -> list[set[str]]:
  """The strongly connected components of more than one module (Tarjan)."""
  index, low, stack, on_stack, out = {}, {}, [], set(), []

  def visit(v):
    index[v] = low[v] = len(index)
    stack.append(v)
    on_stack.add(v)
    for w in graph[v]:
      if w not in index:
        visit(w)
        low[v] = min(low[v], low[w])
      elif w in on_stack:
        low[v] = min(low[v], index[w])
    if low[v] == index[v]:
      component = set()
      while True:
        w = stack.pop()
        on_stack.discard(w)
        component.add(w)
        if w == v:
          break
      if len(component) > 1:
        out.append(component)

  for v in sorted(graph):
    if v not in index:
      visit(v)
  return out


def test_cycles_finds_a_cycle():
  assert cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [{"a", "b", "c"}]
  assert cycles({"a": {"b"}, "b": set()}) == []


def test_no_import_cycles():
  graph = import_graph()
  assert "sats_jax.assist.predictor" in graph["sats_jax.assist.bundle"]   # bundle -> predictor, one way
  assert "sats_jax.assist.bundle" not in graph["sats_jax.assist.predictor"]
  assert "sats_jax.assist.evaluate" not in graph["sats_jax.assist.calibration"]   # missions -> calibration
  assert cycles(graph) == []
