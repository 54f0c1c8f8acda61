"""The emulator's module layout: no import cycle among sim/ modules (any import: at module level,
for type checking only, or inside a function), and every module opens with a docstring stating
its job."""

from __future__ import annotations

import ast
from pathlib import Path

from tests.import_graph import find_cycle, import_graph

SIM = Path(__file__).resolve().parents[1] / "sim"


def test_the_cycle_finder_finds_a_planted_cycle():
    assert find_cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": set()}) == ["a", "b", "c", "a"]
    assert find_cycle({"a": {"b"}, "b": set()}) == []


def test_no_import_cycle_in_sim():
    graph = import_graph(SIM, "sim")
    assert {"sim.vehicle", "sim.navigator", "sim.streams", "sim.channel"} <= graph.keys()
    assert graph["sim.vehicle"] >= {"sim.navigator", "sim.channel"}
    assert find_cycle(graph) == []


def test_every_sim_module_opens_with_a_docstring():
    missing = [p.name for p in sorted(SIM.glob("*.py"))
               if p.stat().st_size and not ast.get_docstring(ast.parse(p.read_text()))]
    assert missing == []
