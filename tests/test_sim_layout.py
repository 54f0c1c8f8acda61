"""The emulator's module layout: no import cycle among sim/ modules (any import: at module level,
for type checking only, or inside a function), and every module opens with a docstring stating
its job."""

from __future__ import annotations

import ast
from pathlib import Path

SIM = Path(__file__).resolve().parents[1] / "sim"


def _imports(tree: ast.Module) -> set[str]:
    """The sim modules a module imports, anywhere in it."""
    out: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            if node.module == "sim":
                out.update(a.name for a in node.names)
            elif node.module.startswith("sim."):
                out.add(node.module.split(".")[1])
        elif isinstance(node, ast.Import):
            out.update(a.name.split(".")[1] for a in node.names if a.name.startswith("sim."))
    return out


def _graph() -> dict[str, set[str]]:
    mods = {p.stem: p for p in SIM.glob("*.py")}
    return {m: _imports(ast.parse(p.read_text())) & mods.keys() for m, p in mods.items()}


def _cycle(graph: dict[str, set[str]]) -> list[str]:
    state: dict[str, int] = {}  # 1: on the stack, 2: done
    stack: list[str] = []

    def visit(m: str) -> list[str]:
        state[m] = 1
        stack.append(m)
        for dep in sorted(graph[m]):
            if state.get(dep) == 1:
                return stack[stack.index(dep):] + [dep]
            if dep not in state and (found := visit(dep)):
                return found
        stack.pop()
        state[m] = 2
        return []

    for m in sorted(graph):
        if m not in state and (found := visit(m)):
            return found
    return []


def test_the_cycle_finder_finds_a_planted_cycle():
    assert _cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": set()}) == ["a", "b", "c", "a"]
    assert _cycle({"a": {"b"}, "b": set()}) == []


def test_no_import_cycle_in_sim():
    graph = _graph()
    assert {"vehicle", "navigator", "streams", "channel"} <= graph.keys()
    assert _cycle(graph) == []


def test_every_sim_module_opens_with_a_docstring():
    missing = [p.name for p in sorted(SIM.glob("*.py"))
               if p.stat().st_size and not ast.get_docstring(ast.parse(p.read_text()))]
    assert missing == []
