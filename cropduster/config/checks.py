"""Mission-specific value checks (point lists, polygons) and short error values; the primitive
checks (numbers, integers, choices) are cropduster.validate's. Each returns the clean value or
raises ConfigError naming the key path, the bad value and why (one line)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import shapely
from shapely.geometry import Polygon
from shapely.validation import explain_validity

from cropduster.config.limits import check_coordinates
from cropduster.errors import ConfigError
from cropduster.validate import real


def check_points(key: str, value: Any, width: int = 2, min_count: int = 1) -> np.ndarray:
    """A list of [x, y] (or [t, x, y]) finite numbers -> read-only float array (k, width)."""
    if isinstance(value, np.ndarray):
        value = value.tolist()
    if not isinstance(value, list | tuple) or len(value) < min_count:
        raise ConfigError(key, value, f"must be a list of at least {min_count} [{width} numbers]")
    rows = []
    for i, p in enumerate(value):
        if not isinstance(p, list | tuple) or len(p) != width:
            raise ConfigError(f"{key}[{i}]", p, f"must be a list of {width} numbers")
        rows.append([real(f"{key}[{i}]", c) for c in p])
    arr = np.array(rows, dtype=float).reshape(-1, width)
    arr.flags.writeable = False
    return arr


def check_polygon(key: str, value: Any) -> Polygon:
    """A simple polygon from a ring of [x, y] vertices (closing vertex optional), or a Polygon.

    The area test comes first so that collinear vertices say "no area", not "invalid"."""
    poly = value if isinstance(value, Polygon) else Polygon(check_points(key, value, 2, 3))
    if not poly.is_empty:
        check_coordinates(key, poly.bounds)
    if poly.is_empty or poly.convex_hull.area <= 0.0:
        raise ConfigError(key, shorten(value), "polygon has no area")
    if not poly.is_valid:
        raise ConfigError(key, shorten(value), f"invalid polygon ({explain_validity(poly)})")
    return shapely.normalize(poly)


def shorten(value: Any) -> Any:
    """Keep one-line error messages short for big values."""
    text = repr(value)
    return value if len(text) <= 120 else text[:117] + "..."


@dataclass(frozen=True)
class Written:
    """Where a spec's value was written in the mission: its key path, the value as written and,
    for a part of it, which part ("no-spray zone 0 is ", "row 2: [x, y] is "). The loader hands
    one to a spec, and the spec's own errors name the key and value the user wrote."""

    key: str
    value: Any
    part: str = ""

    def error(self, reason: str) -> ConfigError:
        """A ConfigError for this written value with `reason` (after the part it names)."""
        return ConfigError(self.key, self.value, f"{self.part}{reason}")
