"""A vehicle's EKF origin as a fixed local frame: cropduster.geo's WGS84 <-> ENU conversions
(the same functions, so the same numbers bit for bit) with the origin's ECEF position and
rotation computed once instead of on every call — GLOBAL_POSITION_INT is built ~100 times per
wall second per drone, and the per-call set-up was most of its cost.
"""

from __future__ import annotations

import numpy as np

from cropduster import geo


class LocalFrame:
    """ENU metres around ``origin`` (a cropduster.geo.GeoOrigin that never moves)."""

    def __init__(self, origin: geo.GeoOrigin) -> None:
        self.origin = origin
        self._ecef0 = geo._ecef(origin.lat_deg, origin.lon_deg, origin.alt_m)
        self._rot = origin._rotation()
        self._rot_t = self._rot.T

    def to_geodetic(self, east_m: float, north_m: float, up_m: float = 0.0
                    ) -> tuple[float, float, float]:
        """Local ENU -> WGS84 (lat_deg, lon_deg, alt_m), as GeoOrigin.to_geodetic."""
        d = self._rot_t @ np.array([east_m, north_m, up_m], dtype=float)
        return geo._geodetic(self._ecef0 + d)

    def to_enu(self, lat_deg: float, lon_deg: float, alt_m: float = 0.0
               ) -> tuple[float, float, float]:
        """WGS84 -> local (east_m, north_m, up_m), as GeoOrigin.to_enu."""
        e, n, u = self._rot @ (geo._ecef(lat_deg, lon_deg, alt_m) - self._ecef0)
        return float(e), float(n), float(u)
