"""A package's static import graph, read with `ast` (every import counts: module level, under
TYPE_CHECKING, inside a function), and a cycle finder over it; used by the layout tests."""

from __future__ import annotations

import ast
from pathlib import Path


def module_names(root: Path, package: str) -> dict[str, Path]:
    """Dotted module name -> file, for every .py under root (the directory of `package`);
    a package's __init__.py is the package's own name."""
    out: dict[str, Path] = {}
    for p in sorted(root.rglob("*.py")):
        parts = [package, *p.relative_to(root).with_suffix("").parts]
        if parts[-1] == "__init__":
            parts.pop()
        out[".".join(parts)] = p
    return out


def imports(tree: ast.Module, name: str, modules: set[str], is_package: bool = False) -> set[str]:
    """The modules in `modules` that module `name` imports by name, anywhere in it.

    `from P import a` is an edge to P.a when that is a module, else to P; `import P.Q` an edge to
    the longest prefix in `modules`. Importing P.Q.m runs P and P.Q first, so those packages are
    edges too, except the importer's own parents (already running when it runs)."""
    here = name if is_package else name.rpartition(".")[0]
    out: set[str] = set()

    def target(dotted: str) -> None:
        while dotted and dotted not in modules:
            dotted = dotted.rpartition(".")[0]
        if dotted:
            out.add(dotted)

    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                anchor = here.split(".")[: len(here.split(".")) - node.level + 1]
                base = ".".join([*anchor, base] if base else anchor)
            for alias in node.names:
                if f"{base}.{alias.name}" in modules:
                    out.add(f"{base}.{alias.name}")
                else:
                    target(base)
        elif isinstance(node, ast.Import):
            for alias in node.names:
                target(alias.name)
    own = {".".join(name.split(".")[:k]) for k in range(1, name.count(".") + 2)}
    for dotted in list(out):
        parts = dotted.split(".")
        out.update(a for k in range(1, len(parts)) if (a := ".".join(parts[:k])) in modules and a not in own)
    out.discard(name)
    return out


def import_graph(root: Path, package: str) -> dict[str, set[str]]:
    """Module -> the package's modules it imports (see imports)."""
    files = module_names(root, package)
    mods = set(files)
    return {m: imports(ast.parse(p.read_text()), m, mods, p.name == "__init__.py") for m, p in files.items()}


def find_cycle(graph: dict[str, set[str]]) -> list[str]:
    """One import cycle as [a, b, ..., a] (the first in name order), or [] if there is none."""
    state: dict[str, int] = {}  # 1: on the stack, 2: done
    stack: list[str] = []

    def visit(m: str) -> list[str]:
        state[m] = 1
        stack.append(m)
        for dep in sorted(graph[m]):
            if state.get(dep) == 1:
                return stack[stack.index(dep) :] + [dep]
            if dep not in state and (found := visit(dep)):
                return found
        stack.pop()
        state[m] = 2
        return []

    for m in sorted(graph):
        if m not in state and (found := visit(m)):
            return found
    return []
