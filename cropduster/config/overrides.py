"""Command-line overrides: 'key.path=value' strings parsed (the value as TOML) and applied to a
copy of a mission's TOML tree before validation, so an override is checked like the file."""

from __future__ import annotations

import re
import tomllib
from collections.abc import Iterable, Mapping
from typing import Any

from cropduster.config.checks import shorten
from cropduster.config.frozen import thaw
from cropduster.errors import ConfigError

_SEGMENT = re.compile(r"([^.\[\]]+)|\[(\d+)\]")


def _split_key(key: str) -> list[str | int]:
    """'sources[0].rate' or 'sources.0.rate' -> ['sources', 0, 'rate']."""
    parts: list[str | int] = []
    for name, index in _SEGMENT.findall(key):
        if index:
            parts.append(int(index))
        elif name.isdigit():
            parts.append(int(name))
        else:
            parts.append(name.strip())
    return parts


def parse_override(text: str) -> tuple[str, Any]:
    """'model.alpha=0.8' -> ('model.alpha', 0.8). The value is read as a TOML value; a bare word
    that is not valid TOML (e.g. `control.law=lawnmower`) is taken as a string."""
    if not isinstance(text, str) or "=" not in text:
        raise ConfigError("--set", text, "must be key.path=value")
    key, value = (s.strip() for s in text.split("=", 1))
    if not key or not _split_key(key):
        raise ConfigError("--set", text, "empty key path")
    try:
        parsed = tomllib.loads(f"v = {value}")["v"]
    except tomllib.TOMLDecodeError:
        parsed = value
    return key, parsed


def apply_overrides(tree: Mapping[str, Any], overrides: Iterable[str]) -> dict[str, Any]:
    """Return a deep copy of `tree` with each 'key.path=value' set (tables created as needed)."""
    out: dict[str, Any] = thaw(tree)  # a deep, mutable copy
    for text in overrides:
        key, value = parse_override(text)
        parts = _split_key(key)
        node: Any = out
        for depth, part in enumerate(parts):
            last = depth == len(parts) - 1
            here = key if last else ".".join(str(p) for p in parts[: depth + 1])
            if isinstance(part, int):
                if not isinstance(node, list) or not -len(node) <= part < len(node):
                    raise ConfigError(here, part, "no such list element")
                if last:
                    node[part] = value
                else:
                    node = node[part]
            else:
                if not isinstance(node, dict):
                    raise ConfigError(here, shorten(node), "is not a table")
                if last:
                    node[part] = value
                else:
                    node = node.setdefault(part, {} if not isinstance(parts[depth + 1], int) else [])
    return out
