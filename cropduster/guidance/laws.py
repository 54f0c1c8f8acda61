"""Spray laws: what a law may read (`SprayContext`: sensor readings only, never the truth), the
registry of named laws with their checked parameters, the rate limits every law output passes,
and the two laws of the paper's family (original, proportional).

Positions are model units (the field's), rates are amount per model time unit.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any, TypeVar

import numpy as np

from cropduster.errors import ConfigError
from cropduster.validate import nonneg

__all__ = [
    "SprayContext",
    "SprayLaw",
    "SPRAY_LAWS",
    "register_spray_law",
    "make_spray_law",
    "limit_rates",
    "OriginalLaw",
    "ProportionalLaw",
]


@dataclass(frozen=True)
class SprayContext:
    """What a spray law may look at: sensor readings only, never the truth field.

    Positions are model units (the field's), rates are amount per model time unit.
    `assignment[q]` is the index of the vehicle whose Voronoi cell holds sensor q.
    """

    t: float
    dt: float
    positions: np.ndarray
    sensor_positions: np.ndarray
    readings: np.ndarray
    assignment: np.ndarray
    payload_left: np.ndarray
    max_rate: float
    footprint_radius: float


SprayLaw = Callable[[SprayContext], np.ndarray]
SPRAY_LAWS: dict[str, Callable[..., SprayLaw]] = {}


_Factory = TypeVar("_Factory", bound=Callable[..., Any])


def register_spray_law(name: str) -> Callable[[_Factory], _Factory]:
    """Decorator: register a factory `f(**params) -> SprayLaw` (a function, or a class whose
    instances are laws) under `name`."""

    def deco(factory: _Factory) -> _Factory:
        """Register `factory` under the decorator's name and hand it back unchanged."""
        SPRAY_LAWS[name] = factory
        return factory

    return deco


def make_spray_law(
    law: str | SprayLaw, params: Mapping[str, Any] | None = None, *, key: str = "law", params_key: str = ""
) -> SprayLaw:
    """A law by registered name with parameters, or any callable passed through unchanged.

    Raises ConfigError before anything runs, naming `key` for an unknown law and
    `params_key`.name for an unknown, mistyped or out-of-range parameter (a mission passes
    key="control.law", params_key="control.params"; the law's own check names the parameter)."""
    params = dict(params or {})
    where = f"{params_key}." if params_key else ""
    if callable(law):
        if params:
            first = sorted(params)[0]
            raise ConfigError(f"{where}{first}", params[first], "parameters only apply to a named law")
        return law
    if law not in SPRAY_LAWS:
        raise ConfigError(key, law, f"unknown spray law; known: {sorted(SPRAY_LAWS)}")
    factory = SPRAY_LAWS[law]
    if dataclasses.is_dataclass(factory):
        known = [f.name for f in dataclasses.fields(factory) if f.init]
        for name in params:
            if name not in known:
                raise ConfigError(
                    f"{where}{name}", params[name], f"not a parameter of law {law!r}; known: {known}"
                )
    try:
        return factory(**params)
    except TypeError as exc:
        name = sorted(params)[0] if params else "params"
        raise ConfigError(
            f"{where}{name}", params.get(name), f"bad parameters for law {law!r}: {exc}"
        ) from None
    except ConfigError as exc:  # the law checked one of its parameters: place it under params_key
        if not where:
            raise
        raise ConfigError(f"{where}{exc.key}", exc.value, exc.reason) from None


def limit_rates(rates: np.ndarray, ctx: SprayContext) -> np.ndarray:
    """Clip law output to [0, max_rate] and to what the tank holds for this step (the tank is
    charged rate x dt, so a vehicle never releases more than its payload)."""
    r = np.nan_to_num(np.asarray(rates, dtype=float).reshape(-1), nan=0.0, posinf=ctx.max_rate)
    r = np.clip(r, 0.0, ctx.max_rate)
    left = np.maximum(ctx.payload_left, 0.0)
    r = np.minimum(r, left / ctx.dt)
    r[left <= 0] = 0.0
    return r


def _cell_means(ctx: SprayContext) -> np.ndarray:
    """Mean reading in each vehicle's Voronoi cell (0 for a cell without sensors)."""
    n = len(ctx.positions)
    sums = np.bincount(ctx.assignment, weights=ctx.readings, minlength=n)[:n]
    counts = np.bincount(ctx.assignment, minlength=n)[:n]
    return np.divide(sums, counts, out=np.zeros(n), where=counts > 0)


@dataclass(frozen=True)
class OriginalLaw:
    """FO-Diff-MAS2D's law: rate_i = k·(payload left)·(mean reading in vehicle i's cell)."""

    k: float = 1.0

    def __post_init__(self) -> None:
        object.__setattr__(self, "k", nonneg("k", self.k))

    def __call__(self, ctx: SprayContext) -> np.ndarray:
        return self.k * np.maximum(ctx.payload_left, 0.0) * np.maximum(_cell_means(ctx), 0.0)


@dataclass(frozen=True)
class ProportionalLaw:
    """rate_i = k·(estimated pest amount under the footprint) = k·(mean reading within the
    footprint, or the nearest sensor's if none is inside)·(footprint area)."""

    k: float = 1.0

    def __post_init__(self) -> None:
        object.__setattr__(self, "k", nonneg("k", self.k))

    def __call__(self, ctx: SprayContext) -> np.ndarray:
        d = np.linalg.norm(ctx.positions[:, None, :] - ctx.sensor_positions[None, :, :], axis=2)
        inside = d <= ctx.footprint_radius
        counts = inside.sum(axis=1)
        sums = (inside * ctx.readings[None, :]).sum(axis=1)
        nearest = ctx.readings[np.argmin(d, axis=1)]
        mean = np.where(counts > 0, sums / np.maximum(counts, 1), nearest)
        area = math.pi * ctx.footprint_radius**2
        return self.k * np.maximum(mean, 0.0) * area


register_spray_law("original")(OriginalLaw)
register_spray_law("proportional")(ProportionalLaw)
