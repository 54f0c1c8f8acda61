"""The one place frames change: WGS84 lon/lat/alt <-> local ENU metres <-> MAVLink NED.

Local frame: a tangent plane at the field origin, x = east, y = north, z = up, metres.
MAVLink LOCAL_NED: x = north, y = east, z = down. WGS84 <-> ECEF is PROJ's (pyproj, +proj=cart:
exact, including the iterative inverse); ECEF <-> ENU is the rotation to the origin's tangent
plane (EPSG method 9836), done here, so a new origin costs microseconds, not a new PROJ pipeline
(~0.6 ms). Faster per point than the hand-written ECEF code it replaced (bench/geo.py).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache

from pyproj import Transformer


@lru_cache(maxsize=1)
def _cart() -> Transformer:
    """WGS84 geodetic (lon, lat in degrees, h in m) <-> ECEF metres; pyproj Transformers are
    thread-safe (pyproj >= 3.1), so one serves every origin and thread."""
    return Transformer.from_pipeline("+proj=cart +ellps=WGS84")


@lru_cache(maxsize=4096)
def _frame(lat_deg: float, lon_deg: float, alt_m: float) -> tuple[tuple[float, ...], tuple[float, ...]]:
    """The origin's ECEF position and the rows of its ECEF -> ENU rotation."""
    x0, y0, z0 = _cart().transform(lon_deg, lat_deg, alt_m)
    lat, lon = math.radians(lat_deg), math.radians(lon_deg)
    sl, cl, so, co = math.sin(lat), math.cos(lat), math.sin(lon), math.cos(lon)
    return (x0, y0, z0), (-so, co, 0.0, -sl * co, -sl * so, cl, cl * co, cl * so, sl)


@dataclass(frozen=True)
class GeoOrigin:
    """Anchor of the local ENU frame: WGS84 latitude/longitude in degrees, altitude in metres."""

    lat_deg: float
    lon_deg: float
    alt_m: float = 0.0

    def __post_init__(self) -> None:
        if not (math.isfinite(self.lat_deg) and -90.0 <= self.lat_deg <= 90.0):
            raise ValueError(f"lat_deg = {self.lat_deg!r}: must be a finite latitude in [-90, 90]")
        if not (math.isfinite(self.lon_deg) and -180.0 <= self.lon_deg <= 180.0):
            raise ValueError(f"lon_deg = {self.lon_deg!r}: must be a finite longitude in [-180, 180]")
        if not math.isfinite(self.alt_m):
            raise ValueError(f"alt_m = {self.alt_m!r}: must be finite")

    def to_enu(self, lat_deg: float, lon_deg: float, alt_m: float = 0.0) -> tuple[float, float, float]:
        """WGS84 -> local (east_m, north_m, up_m)."""
        (x0, y0, z0), (a, b, c, d, e, f, g, h, i) = _frame(self.lat_deg, self.lon_deg, self.alt_m)
        x, y, z = _cart().transform(lon_deg, lat_deg, alt_m)
        dx, dy, dz = x - x0, y - y0, z - z0
        return a * dx + b * dy + c * dz, d * dx + e * dy + f * dz, g * dx + h * dy + i * dz

    def to_geodetic(self, east_m: float, north_m: float, up_m: float = 0.0) -> tuple[float, float, float]:
        """Local ENU -> WGS84 (lat_deg, lon_deg, alt_m)."""
        (x0, y0, z0), (a, b, c, d, e, f, g, h, i) = _frame(self.lat_deg, self.lon_deg, self.alt_m)
        x = x0 + a * east_m + d * north_m + g * up_m  # the transpose: ENU -> ECEF
        y = y0 + b * east_m + e * north_m + h * up_m
        z = z0 + c * east_m + f * north_m + i * up_m
        lon, lat, alt = _cart().transform(x, y, z, direction="INVERSE")
        return lat, lon, alt


def enu_to_ned(east_m: float, north_m: float, up_m: float = 0.0) -> tuple[float, float, float]:
    """Local ENU -> MAVLink LOCAL_NED (north_m, east_m, down_m)."""
    return north_m, east_m, -up_m


def ned_to_enu(north_m: float, east_m: float, down_m: float = 0.0) -> tuple[float, float, float]:
    """MAVLink LOCAL_NED -> local ENU (east_m, north_m, up_m)."""
    return east_m, north_m, -down_m


def degE7(deg: float) -> int:
    """Degrees -> MAVLink INT degrees * 1e7 (rounded)."""
    return int(round(deg * 1e7))


def from_degE7(value: int) -> float:
    """MAVLink INT degrees * 1e7 -> degrees."""
    return value / 1e7
