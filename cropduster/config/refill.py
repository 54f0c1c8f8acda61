"""The `[refill]` table: the tender the team refills at (`station_m`, default each drone's home),
how many drones it serves at once (`stations`), the service time (`refill_s`, which sets
`vehicles.refill_s`), the queue rule, what a waiting drone does and whether the team staggers.

The trigger itself is `vehicles.refill_below` (a fraction of the tank, litres with [product] or
model units alike). A mission with neither keeps the dry-tank cycle (RTL home when the tank is
empty); the cycle is run by cropduster.refills (docs/design.md#refills).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from shapely.geometry import Point, Polygon

from cropduster.config.checks import check_points, shorten
from cropduster.errors import ConfigError
from cropduster.validate import boolean, choice, integer, nonneg

__all__ = ["RefillSpec", "QUEUE_RULES", "WAIT_KINDS", "read_refill", "check_station", "station_points"]

QUEUE_RULES = ("urgent", "shortest")  # least left first, or the shortest trip to the station first
WAIT_KINDS = ("hover", "land")  # a queued drone hovers at its hold point, or lands there


@dataclass(frozen=True, eq=False)
class RefillSpec:
    """The refill tender: where (metres, None: each drone's home), how many drones it serves at
    once, the service time (s; None: vehicles.refill_s), the queue rule, the wait, and whether
    the team staggers its refills."""

    station_m: np.ndarray | None = None
    stations: int = 1
    refill_s: float | None = None
    queue: str = "urgent"
    wait: str = "hover"
    stagger: bool = True

    def __post_init__(self) -> None:
        """Check every value as its key in [refill]."""
        if self.station_m is not None:
            pt = check_points("refill.station_m", [self.station_m], 2, 1)
            object.__setattr__(self, "station_m", pt[0])
        integer("refill.stations", self.stations, 1, 256)
        if self.refill_s is not None:
            object.__setattr__(self, "refill_s", float(nonneg("refill.refill_s", self.refill_s)))
        choice("refill.queue", self.queue, QUEUE_RULES)
        choice("refill.wait", self.wait, WAIT_KINDS)
        object.__setattr__(self, "stagger", boolean("refill.stagger", self.stagger))

    def stations_m(self, homes_m: np.ndarray) -> np.ndarray:
        """Each drone's station (n, 2): the tender's point, or the drone's own home."""
        homes = np.asarray(homes_m, dtype=float).reshape(-1, 2)
        if self.station_m is None:
            return homes.copy()
        return np.repeat(np.asarray(self.station_m, dtype=float).reshape(1, 2), len(homes), axis=0)


def read_refill(data: Any) -> RefillSpec | None:
    """[refill] -> RefillSpec; None when the mission has no such table (the dry-tank cycle home)."""
    if data is None:
        return None
    if not isinstance(data, Mapping):
        raise ConfigError("refill", shorten(data), "must be a table")
    known = tuple(f.name for f in dataclasses.fields(RefillSpec))
    for k in data:
        if k not in known:
            raise ConfigError(
                f"refill.{k}", shorten(data[k]), f"unknown key (known here: {', '.join(known)})"
            )
    return RefillSpec(**dict(data))


def station_points(refill: RefillSpec | None, homes_m: np.ndarray) -> np.ndarray:
    """Each drone's station (n, 2) in metres: the tender's point, or its home without one."""
    homes = np.asarray(homes_m, dtype=float).reshape(-1, 2)
    return homes.copy() if refill is None else refill.stations_m(homes)


def check_station(refill: RefillSpec, polygon: Polygon, no_spray: Sequence[Polygon], margin_m: float) -> None:
    """A station the drones cannot reach is refused: they fly only inside the field polygon less
    `vehicles.fence_margin_m`, outside its no-spray zones (docs/design.md#the-safety-layer)."""
    if refill.station_m is None:
        return
    pt = Point(float(refill.station_m[0]), float(refill.station_m[1]))
    where = [float(v) for v in refill.station_m]
    if not polygon.covers(pt):
        why = "outside the field polygon: the drones never leave it (the geofence), so they cannot reach it"
        raise ConfigError("refill.station_m", where, why)
    if margin_m > 0 and not polygon.buffer(-margin_m).covers(pt):
        raise ConfigError(
            "refill.station_m", where, f"within vehicles.fence_margin_m = {margin_m:g} m of the field edge"
        )
    if any(z.covers(pt) for z in no_spray):
        raise ConfigError("refill.station_m", where, "in a no-spray zone: the drones never fly over one")
