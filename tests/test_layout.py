"""The planner's module layout: no import cycle among the cropduster package's modules (any
import: at module level, for type checking only, or inside a function), and every module opens
with a docstring stating its job. (sim/ has its own: tests/test_sim_layout.py.)"""

from __future__ import annotations

import ast
import textwrap
from pathlib import Path

from tests.import_graph import find_cycle, import_graph, imports

PACKAGE = Path(__file__).resolve().parents[1] / "cropduster"
# Edges left out of the check, each with the reason. cropduster/field/ is another branch's (its
# speed work): schemes.py names model.FieldModel under TYPE_CHECKING; drop this entry once it
# does not (a Protocol in schemes, as sim/view.py does for the emulator).
ALLOWED = {("cropduster.field.schemes", "cropduster.field.model")}


def test_imports_are_read_in_every_form_and_place():
    mods = {"p", "p.a", "p.b", "p.sub", "p.sub.c", "p.sub.d"}
    src = textwrap.dedent("""
        from typing import TYPE_CHECKING
        import os
        from p import a             # a submodule by name
        from p.sub import CONSTANT  # a name from a package: its __init__
        import p.sub.c as c
        from . import d             # relative, inside p.sub
        if TYPE_CHECKING:
            from ..b import Thing   # relative, two levels up
        def f():
            from p.sub.c import g   # inside a function; p.sub.c is already an edge
    """)
    assert imports(ast.parse(src), "p.sub.c", mods) == {"p.a", "p.sub", "p.sub.d", "p.b"}
    assert imports(ast.parse("from . import c\nfrom .d import x"), "p.sub", mods,
                   is_package=True) == {"p.sub.c", "p.sub.d"}


def test_no_import_cycle_in_cropduster():
    graph = import_graph(PACKAGE, "cropduster")
    assert {"cropduster.config.specs", "cropduster.sensors", "cropduster.link.vehicle",
            "cropduster.missionfiles.items", "cropduster.field.model"} <= graph.keys()
    assert "cropduster.config.checks" in graph["cropduster.config.specs"]
    for a, b in ALLOWED:
        graph[a].discard(b)
    assert find_cycle(graph) == []


def test_every_cropduster_module_opens_with_a_docstring():
    missing = [str(p.relative_to(PACKAGE)) for p in sorted(PACKAGE.rglob("*.py"))
               if p.stat().st_size and not ast.get_docstring(ast.parse(p.read_text()))]
    assert missing == []
