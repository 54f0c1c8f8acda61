"""A small TOML writer for mission trees (tables, arrays of tables, scalars, inline arrays):
`Mission.to_toml()` writes the tree a mission was built from so that it loads back equal."""

from __future__ import annotations

import json
import math
import re
from collections.abc import Mapping
from typing import Any


def _toml_value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if math.isnan(v):
            return "nan"
        if math.isinf(v):
            return "inf" if v > 0 else "-inf"
        return repr(v)
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, list | tuple):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    if isinstance(v, Mapping):
        return "{" + ", ".join(f"{_toml_key(k)} = {_toml_value(x)}" for k, x in v.items()) + "}"
    raise TypeError(f"cannot write {type(v).__name__} to TOML")


def _toml_key(k: str) -> str:
    return k if re.fullmatch(r"[A-Za-z0-9_-]+", k) else json.dumps(k)


def _is_table_array(v: Any) -> bool:
    return isinstance(v, list | tuple) and bool(v) and all(isinstance(x, Mapping) for x in v)


def dumps_toml(tree: Mapping[str, Any], _prefix: str = "") -> str:
    """A small TOML writer for mission trees (tables, arrays of tables, scalars, inline arrays)."""
    lines = []
    for k, v in tree.items():
        if not isinstance(v, Mapping) and not _is_table_array(v):
            lines.append(f"{_toml_key(k)} = {_toml_value(v)}")
    for k, v in tree.items():
        name = f"{_prefix}{_toml_key(k)}"
        if isinstance(v, Mapping):
            lines.append(f"\n[{name}]")
            lines.append(dumps_toml(v, name + "."))
        elif _is_table_array(v):
            for item in v:
                lines.append(f"\n[[{name}]]")
                lines.append(dumps_toml(item, name + "."))
    return "\n".join(line for line in lines if line != "")
