"""The one place frames change: WGS84 lon/lat/alt <-> local ENU metres <-> MAVLink NED.

Local frame: a tangent plane at the field origin, x = east, y = north, z = up, metres.
MAVLink LOCAL_NED: x = north, y = east, z = down. WGS84 <-> ENU is PROJ's exact geodetic ->
geocentric -> topocentric pipeline (EPSG methods 9602 and 9836, through pyproj), not flat-earth.
PROJ is a well-kept implementation and, called per point, faster than the hand-written ECEF
code it replaced (bench/geo.py: ~1-2 us against ~12-40 us a conversion).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache

from pyproj import Transformer


@lru_cache(maxsize=1024)
def _topocentric(lat_deg: float, lon_deg: float, alt_m: float) -> Transformer:
    """WGS84 (lon, lat, h) <-> ENU at the given origin; one transformer per origin, cached.

    pyproj Transformers are thread-safe (pyproj >= 3.1), so threads may share the cached one."""
    return Transformer.from_pipeline(
        "+proj=pipeline +step +proj=cart +ellps=WGS84 +step +proj=topocentric +ellps=WGS84 "
        f"+lat_0={lat_deg!r} +lon_0={lon_deg!r} +h_0={alt_m!r}"
    )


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
        return _topocentric(self.lat_deg, self.lon_deg, self.alt_m).transform(lon_deg, lat_deg, alt_m)

    def to_geodetic(self, east_m: float, north_m: float, up_m: float = 0.0) -> tuple[float, float, float]:
        """Local ENU -> WGS84 (lat_deg, lon_deg, alt_m)."""
        lon, lat, alt = _topocentric(self.lat_deg, self.lon_deg, self.alt_m).transform(
            east_m, north_m, up_m, direction="INVERSE")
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
