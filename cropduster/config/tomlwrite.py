"""Mission trees as TOML text, written by tomli-w: `Mission.to_toml()` writes the tree a mission
was built from so that it loads back equal (tables, arrays of tables, scalars, arrays)."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import tomli_w


def dumps_toml(tree: Mapping[str, Any]) -> str:
    """`tree` as TOML text (tomli-w); TypeError names a value TOML cannot hold (e.g. None)."""
    return tomli_w.dumps(tree)
