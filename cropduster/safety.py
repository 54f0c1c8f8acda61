"""Safety clamps between guidance and vehicles: geofence, no-spray zones, tank and link cut-offs.

Rules (local metres, x east / y north):
- A goal or setpoint outside the field polygon is moved to the nearest point of the field
  (shrunk by `margin_m`, when that leaves a non-empty polygon) and the clamp is reported.
- Spray is allowed only when the vehicle's position is inside the field, the tank is not
  empty, the link is up, the footprint disc (radius r around the vehicle) does not touch any
  no-spray zone, and the part of the disc inside the field's bounding box lies inside the
  field polygon. The field model covers the bounding box and clips deposits to it, so a disc
  may overhang the bounding box's edges (otherwise a rectangle's edge strips could never be
  treated) but not a polygon edge inside the box (an L-field's notch: pesticide would land
  off the field). Tolerance 1e-9 x the field's size.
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
    _off_field: object = field(init=False, repr=False, compare=False)
    _tol: float = field(init=False, repr=False, compare=False)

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
        xmin, ymin, xmax, ymax = self.polygon.bounds
        off = shapely.box(xmin, ymin, xmax, ymax).difference(self.polygon)
        off = None if off.is_empty or off.area == 0 else off
        if off is not None:
            shapely.prepare(off)
        object.__setattr__(self, "_off_field", off)
        object.__setattr__(self, "_tol", 1e-9 * max(xmax - xmin, ymax - ymin))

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

    def footprint_inside(self, xy: np.ndarray, radius_m: float) -> np.ndarray:
        """True where the footprint disc, cut to the field's bounding box, lies in the field:
        no point of (bounding box minus field) is closer than radius_m (less the tolerance)."""
        pts = np.asarray(xy, dtype=float).reshape(-1, 2)
        if self._off_field is None:
            return np.ones(len(pts), dtype=bool)
        d = shapely.distance(self._off_field, shapely.points(pts))
        return d >= radius_m - self._tol


@dataclass(frozen=True)
class SprayGate:
    """The spray cut-off: zero unless in the field, footprint on the field (see the module
    rules), clear of no-spray zones, tank and link OK."""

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
        ok &= self.fence.footprint_inside(pts, self.footprint_radius_m)
        ok &= np.asarray(payload_left, dtype=float).reshape(-1) > 0
        ok &= np.broadcast_to(np.asarray(link_ok, dtype=bool), ok.shape)
        return ok

    def apply(self, rates: np.ndarray, positions_m: np.ndarray, payload_left: np.ndarray,
              link_ok: Sequence[bool] | np.ndarray | bool = True) -> np.ndarray:
        """Rates with every disallowed vehicle's spray set to zero."""
        r = np.asarray(rates, dtype=float).reshape(-1)
        return np.where(self.allowed(positions_m, payload_left, link_ok), r, 0.0)
