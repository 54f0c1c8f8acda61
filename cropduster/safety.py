"""Safety clamps between guidance and vehicles: geofence, no-spray zones, tank and link cut-offs.

Rules (local metres, x east / y north):
- A goal or setpoint outside the field polygon is moved to the nearest point of the field
  (shrunk by `margin_m`, when that leaves a non-empty polygon) and the clamp is reported.
- Spray is allowed only when the vehicle's position is inside the field, the tank is not
  empty, the link is up, and the footprint disc (radius r around the vehicle) does not touch
  any no-spray zone. The footprint may overhang the *outer* field edge (the field model clips
  the deposit to the field), otherwise the edge strips of a field could never be treated.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
import shapely
from shapely.geometry import Point, Polygon
from shapely.ops import nearest_points

__all__ = ["Clamp", "Geofence", "SprayGate"]


@dataclass(frozen=True)
class Clamp:
    """One goal moved back into the field: which vehicle, from where, to where (metres)."""

    index: int
    requested: tuple[float, float]
    clamped: tuple[float, float]

    @property
    def distance_m(self) -> float:
        return float(np.hypot(self.requested[0] - self.clamped[0],
                              self.requested[1] - self.clamped[1]))


@dataclass(frozen=True)
class Geofence:
    """The field polygon (and no-spray zones) with point clamps and spray checks."""

    polygon: Polygon
    no_spray: tuple[Polygon, ...] = ()
    margin_m: float = 0.0
    _inner: Polygon = field(init=False, repr=False, compare=False)
    _zones: object = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        if not isinstance(self.polygon, Polygon) or self.polygon.is_empty:
            raise ValueError(f"polygon = {self.polygon!r}: need a non-empty shapely Polygon")
        if not self.margin_m >= 0:
            raise ValueError(f"margin_m = {self.margin_m!r}: must be >= 0")
        inner = self.polygon.buffer(-self.margin_m) if self.margin_m > 0 else self.polygon
        if inner.is_empty:
            inner = self.polygon
        object.__setattr__(self, "no_spray", tuple(self.no_spray))
        object.__setattr__(self, "_inner", inner)
        zones = shapely.union_all(list(self.no_spray)) if self.no_spray else None
        if zones is not None:
            shapely.prepare(zones)
        shapely.prepare(self.polygon)
        object.__setattr__(self, "_zones", zones)

    def contains(self, xy: np.ndarray) -> np.ndarray:
        """Inside-or-on-boundary test for points (k, 2)."""
        pts = np.asarray(xy, dtype=float).reshape(-1, 2)
        return shapely.covers(self.polygon, shapely.points(pts))

    def clamp(self, goals: np.ndarray) -> tuple[np.ndarray, list[Clamp]]:
        """Goals (k, 2) with every outside point moved to the nearest inside point."""
        g = np.array(goals, dtype=float).reshape(-1, 2)
        out: list[Clamp] = []
        inside = shapely.covers(self._inner, shapely.points(g))
        for i in np.flatnonzero(~inside):
            q = nearest_points(self._inner, Point(g[i]))[0]
            req = (float(g[i, 0]), float(g[i, 1]))
            g[i] = (q.x, q.y)
            out.append(Clamp(int(i), req, (q.x, q.y)))
        return g, out

    def footprint_clear(self, xy: np.ndarray, radius_m: float) -> np.ndarray:
        """True where the footprint disc around each point touches no no-spray zone."""
        pts = np.asarray(xy, dtype=float).reshape(-1, 2)
        if self._zones is None:
            return np.ones(len(pts), dtype=bool)
        d = shapely.distance(self._zones, shapely.points(pts))
        return d > radius_m


@dataclass(frozen=True)
class SprayGate:
    """The spray cut-off: zero unless in the field, clear of no-spray zones, tank and link OK."""

    fence: Geofence
    footprint_radius_m: float

    def allowed(
        self,
        positions_m: np.ndarray,
        payload_left: np.ndarray,
        link_ok: Sequence[bool] | np.ndarray | bool = True,
    ) -> np.ndarray:
        """Boolean per vehicle: may it spray now?"""
        pts = np.asarray(positions_m, dtype=float).reshape(-1, 2)
        ok = self.fence.contains(pts)
        ok &= self.fence.footprint_clear(pts, self.footprint_radius_m)
        ok &= np.asarray(payload_left, dtype=float).reshape(-1) > 0
        ok &= np.broadcast_to(np.asarray(link_ok, dtype=bool), ok.shape)
        return ok

    def apply(self, rates: np.ndarray, positions_m: np.ndarray, payload_left: np.ndarray,
              link_ok: Sequence[bool] | np.ndarray | bool = True) -> np.ndarray:
        """Rates with every disallowed vehicle's spray set to zero."""
        r = np.asarray(rates, dtype=float).reshape(-1)
        return np.where(self.allowed(positions_m, payload_left, link_ok), r, 0.0)
