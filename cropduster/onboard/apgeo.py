"""ArduPilot's own flat-earth arithmetic on Locations (degrees x 1e7), so that the planner writes
vertices in exactly the frame the vehicle's ``Location:get_distance_NE`` measures.

ArduPilot (libraries/AP_Common/Location.cpp) takes north = dlat x LATLON_TO_M and east =
dlng x LATLON_TO_M x cos(mean latitude), with integer latitudes/longitudes and a longitude
difference wrapped into +-180 degrees. Both the field's vertices (computed here) and the
vehicle's position (computed on board) go through this one mapping, so the polygon test on
board is consistent whatever the mapping's own distortion (centimetres over a few hundred metres).
"""

from __future__ import annotations

import math

LATLON_TO_M = 0.011131884502145034  # metres per 1e-7 degree of latitude (ArduPilot's constant)
MIN_LONGITUDE_SCALE = 0.01


def to_e7(deg: float) -> int:
    """Degrees -> the integer degrees x 1e7 of a Location (rounded to nearest)."""
    return int(round(deg * 1e7))


def longitude_scale(lat_e7: int) -> float:
    """cos(latitude), at least 0.01: metres of longitude per metre of latitude."""
    return max(math.cos(math.radians(lat_e7 * 1e-7)), MIN_LONGITUDE_SCALE)


def diff_longitude(lng1_e7: int, lng2_e7: int) -> int:
    """lng1 - lng2 (degrees x 1e7) wrapped into +-180 degrees."""
    d = lng1_e7 - lng2_e7
    if d > 1_800_000_000:
        d -= 3_600_000_000
    elif d < -1_800_000_000:
        d += 3_600_000_000
    return d


def distance_ne(lat1_e7: int, lng1_e7: int, lat2_e7: int, lng2_e7: int) -> tuple[float, float]:
    """(north_m, east_m) from location 1 to location 2, as Location:get_distance_NE."""
    mean_lat = int((lat1_e7 + lat2_e7) / 2)  # C integer division truncates toward zero
    return (
        (lat2_e7 - lat1_e7) * LATLON_TO_M,
        diff_longitude(lng2_e7, lng1_e7) * LATLON_TO_M * longitude_scale(mean_lat),
    )
