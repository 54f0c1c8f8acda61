"""The project's module layout, across both installed packages (cropduster and the emulator,
cropduster_sim, which lives in sim/): no import cycle anywhere (any import: module level, under
TYPE_CHECKING, inside a function), the emulator imported only by the CLI layer, no private name
imported from another module, no module over 500 lines, and a docstring opening every module."""

from __future__ import annotations

import ast
import textwrap
from pathlib import Path

from tests.import_graph import find_cycle, imports, module_names

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = {"cropduster": ROOT / "cropduster", "cropduster_sim": ROOT / "sim"}
MAX_LINES = 500
# Modules allowed past MAX_LINES, each with its reason (none today).
LONG_TABLES: dict[str, str] = {}


def whole_graph() -> dict[str, set[str]]:
    """One import graph over both packages, edges across them included."""
    files = {m: p for pkg, root in PACKAGES.items() for m, p in module_names(root, pkg).items()}
    mods = set(files)
    return {m: imports(ast.parse(p.read_text()), m, mods, p.name == "__init__.py") for m, p in files.items()}


def test_the_cycle_finder_finds_a_planted_cycle():
    assert find_cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": set()}) == ["a", "b", "c", "a"]
    assert find_cycle({"a": {"b"}, "b": set()}) == []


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
    assert imports(ast.parse("from . import c\nfrom .d import x"), "p.sub", mods, is_package=True) == {
        "p.sub.c",
        "p.sub.d",
    }
    # another package's submodule runs that package's __init__ first: an edge to it as well
    assert imports(ast.parse("from p.sub.c import g"), "p.a", mods) == {"p.sub.c", "p.sub"}


def test_no_import_cycle_across_the_packages():
    graph = whole_graph()
    assert {
        "cropduster.config.specs",
        "cropduster.sensors",
        "cropduster.link.vehicle",
        "cropduster.missionfiles.items",
        "cropduster.field.model",
        "cropduster_sim.vehicle",
        "cropduster_sim.channel",
    } <= graph.keys()
    assert "cropduster.config.checks" in graph["cropduster.config.specs"]
    assert graph["cropduster_sim.vehicle"] >= {"cropduster_sim.navigator", "cropduster_sim.channel"}
    assert "cropduster.link.codec" in graph["cropduster_sim.framing"]  # a cross-package edge is seen
    assert find_cycle(graph) == []


def test_the_emulator_is_imported_only_by_the_cli_layer():
    graph = whole_graph()
    importers = sorted(
        m
        for m, deps in graph.items()
        if m.startswith("cropduster.") and any(d.startswith("cropduster_sim") for d in deps)
    )
    assert importers, "the demo starts the emulator: the check must see that edge"
    assert [m for m in importers if not m.startswith("cropduster.cli.")] == []


def test_no_module_imports_the_folder_name_sim():
    bad = []
    for root in [*PACKAGES.values(), ROOT / "tests", ROOT / "bench", ROOT / "docs"]:
        for p in sorted(root.rglob("*.py")):
            for node in ast.walk(ast.parse(p.read_text())):
                names = (
                    [a.name for a in node.names]
                    if isinstance(node, ast.Import)
                    else [node.module or ""]
                    if isinstance(node, ast.ImportFrom) and not node.level
                    else []
                )
                bad += [f"{p.relative_to(ROOT)}: {n}" for n in names if n == "sim" or n.startswith("sim.")]
    assert bad == []


def test_no_private_name_is_imported_from_another_module():
    found = []
    for root in PACKAGES.values():
        for p in sorted(root.rglob("*.py")):
            for node in ast.walk(ast.parse(p.read_text())):
                if isinstance(node, ast.ImportFrom):
                    found += [
                        f"{p.relative_to(ROOT)}: {node.module}.{a.name}"
                        for a in node.names
                        if a.name.startswith("_") and not a.name.startswith("__")
                    ]
    assert found == []


def test_no_module_is_longer_than_the_limit():
    long = {
        f"{pkg}:{p.relative_to(root)}": n
        for pkg, root in PACKAGES.items()
        for p in sorted(root.rglob("*.py"))
        if (n := len(p.read_text().splitlines())) > MAX_LINES
    }
    assert {k: v for k, v in long.items() if k not in LONG_TABLES} == {}


def test_every_module_opens_with_a_docstring():
    missing = [
        str(p.relative_to(ROOT))
        for root in PACKAGES.values()
        for p in sorted(root.rglob("*.py"))
        if p.stat().st_size and not ast.get_docstring(ast.parse(p.read_text()))
    ]
    assert missing == []


def test_every_package_folder_is_installed():
    """pyproject lists its packages by hand (the emulator's folder is renamed on install): a new
    subpackage must be added there, or it is missing from a non-editable install."""
    import tomllib

    listed = set(tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]["packages"])
    found = {
        ".".join(("cropduster", *p.parent.relative_to(PACKAGES["cropduster"]).parts))
        for p in PACKAGES["cropduster"].rglob("__init__.py")
    } | {"cropduster_sim"}
    assert listed == found
