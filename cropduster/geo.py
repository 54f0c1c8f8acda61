"""The one place frames change: WGS84 lon/lat/alt <-> local ENU metres <-> MAVLink NED.

Local frame: a tangent plane at the field origin, x = east, y = north, z = up, metres.
MAVLink LOCAL_NED: x = north, y = east, z = down. WGS84 via ECEF (exact, not flat-earth); each
origin's ECEF position and rotation are computed once and cached, so a conversion is plain floats.

Why not pyproj or pymap3d: docs/decisions/geo-frames.md (checked against the EPSG Guidance Note
7-2 topocentric example to the millimetre in tests/test_geo.py).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache

_A = 6378137.0  # WGS84 semi-major axis, m
_F = 1.0 / 298.257223563
_E2 = _F * (2.0 - _F)


def _ecef(lat_deg: float, lon_deg: float, alt_m: float) -> tuple[float, float, float]:
    lat, lon = math.radians(lat_deg), math.radians(lon_deg)
    sl, cl = math.sin(lat), math.cos(lat)
    n = _A / math.sqrt(1.0 - _E2 * sl * sl)
    r = (n + alt_m) * cl
    return r * math.cos(lon), r * math.sin(lon), (n * (1.0 - _E2) + alt_m) * sl


def _geodetic(x: float, y: float, z: float) -> tuple[float, float, float]:
    """ECEF -> (lat_deg, lon_deg, alt_m) by Bowring's iteration (converges in a few steps)."""
    lon = math.atan2(y, x)
    p = math.hypot(x, y)
    lat = math.atan2(z, p * (1.0 - _E2))
    alt = 0.0
    for _ in range(8):
        n = _A / math.sqrt(1.0 - _E2 * math.sin(lat) ** 2)
        alt = p / math.cos(lat) - n
        lat = math.atan2(z, p * (1.0 - _E2 * n / (n + alt)))
    return math.degrees(lat), math.degrees(lon), alt


@lru_cache(maxsize=4096)
def _frame(lat_deg: float, lon_deg: float, alt_m: float) -> tuple[tuple[float, ...], tuple[float, ...]]:
    """An origin's ECEF position and the rows of its ECEF -> ENU rotation (cached per origin)."""
    lat, lon = math.radians(lat_deg), math.radians(lon_deg)
    sl, cl, so, co = math.sin(lat), math.cos(lat), math.sin(lon), math.cos(lon)
    return _ecef(lat_deg, lon_deg, alt_m), (-so, co, 0.0, -sl * co, -sl * so, cl, cl * co, cl * so, sl)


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
        x, y, z = _ecef(lat_deg, lon_deg, alt_m)
        dx, dy, dz = x - x0, y - y0, z - z0
        return a * dx + b * dy + c * dz, d * dx + e * dy + f * dz, g * dx + h * dy + i * dz

    def to_geodetic(self, east_m: float, north_m: float, up_m: float = 0.0) -> tuple[float, float, float]:
        """Local ENU -> WGS84 (lat_deg, lon_deg, alt_m)."""
        (x0, y0, z0), (a, b, c, d, e, f, g, h, i) = _frame(self.lat_deg, self.lon_deg, self.alt_m)
        return _geodetic(
            x0 + a * east_m + d * north_m + g * up_m,  # the transpose: ENU -> ECEF
            y0 + b * east_m + e * north_m + h * up_m,
            z0 + c * east_m + f * north_m + i * up_m,
        )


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
