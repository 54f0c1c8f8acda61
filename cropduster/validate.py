"""The one set of primitive value checks (number, finite, sign, integer range, string, choice,
bool). Each returns the clean value or raises ConfigError(key, value, reason) naming the key path
its caller gives ("model.alpha" for a mission, "alpha" for a FieldModel argument); `error` lets a
layer raise its own ConfigError subclass (sensors: ReadingError)."""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from cropduster.errors import ConfigError

ErrorType = Callable[[str, Any, str], ConfigError]
_NUMBER = (int, float, np.integer, np.floating)
_NOT_NUMBER = (bool, np.bool_)


def real(key: str, value: Any, *, error: ErrorType = ConfigError) -> float:
    """A finite real number (ints and numpy scalars accepted; bools, NaN and infinity refused)."""
    if type(value) is float and math.isfinite(value):  # the common case, checked first
        return value
    if isinstance(value, _NOT_NUMBER) or not isinstance(value, _NUMBER):
        raise error(key, value, "must be a number")
    v = float(value)
    if not math.isfinite(v):
        raise error(key, value, "must be finite (not NaN or infinity)")
    return v


def positive(key: str, value: Any, *, allow_inf: bool = False, error: ErrorType = ConfigError) -> float:
    """A number > 0; finite unless `allow_inf` (then +inf means "no limit")."""
    if allow_inf and isinstance(value, float | np.floating) and value == math.inf:
        return math.inf
    v = real(key, value, error=error)
    if v <= 0.0:
        raise error(key, value, "must be > 0 (inf for no limit)" if allow_inf else "must be > 0")
    return v


def nonneg(key: str, value: Any, *, error: ErrorType = ConfigError) -> float:
    """A finite number >= 0."""
    v = real(key, value, error=error)
    if v < 0.0:
        raise error(key, value, "must be >= 0")
    return v


def in_range(
    key: str, value: Any, lo: float, hi: float, *, lo_open: bool = True, hi_open: bool = False, what: str = ""
) -> float:
    """A finite number in the interval lo..hi ("(lo, hi]" by default); `what` names it."""
    v = real(key, value)
    if not ((lo < v if lo_open else lo <= v) and (v < hi if hi_open else v <= hi)):
        interval = f"{'(' if lo_open else '['}{lo:g}, {hi:g}{')' if hi_open else ']'}"
        raise ConfigError(key, value, f"must be in {interval}" + (f" ({what})" if what else ""))
    return v


def integer(key: str, value: Any, lo: int, hi: int) -> int:
    """An integer (not a bool) in [lo, hi]."""
    if isinstance(value, bool | np.bool_) or not isinstance(value, int | np.integer):
        raise ConfigError(key, value, "must be an integer")
    if not lo <= value <= hi:
        raise ConfigError(key, value, f"must be in [{lo}, {hi}]")
    return int(value)


def string(key: str, value: Any) -> str:
    """A string."""
    if not isinstance(value, str):
        raise ConfigError(key, value, "must be a string")
    return value


def choice(key: str, value: Any, options: Sequence[str]) -> str:
    """One of the option names."""
    s = string(key, value)
    if s not in options:
        raise ConfigError(key, value, f"must be one of {', '.join(options)}")
    return s


def boolean(key: str, value: Any) -> bool:
    """A bool (true or false; 0 and 1 are not)."""
    if not isinstance(value, bool):
        raise ConfigError(key, value, "must be true or false")
    return value
