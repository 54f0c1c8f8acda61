"""WGS84 <-> ENU (cropduster.geo) against independent truths: the EPSG worked example,
closed-form points on the ellipsoid, the textbook ECEF formula, round trips."""

from __future__ import annotations

import math

import numpy as np
import pytest

from cropduster.geo import GeoOrigin, enu_to_ned, ned_to_enu

A = 6378137.0  # WGS84 semi-major axis, m
F = 1.0 / 298.257223563
B = A * (1.0 - F)  # semi-minor axis: 6356752.314245 m
E2 = F * (2.0 - F)


def _dms(d: float, m: float, s: float) -> float:
    return d + m / 60.0 + s / 3600.0


def test_epsg_guidance_note_7_2_topocentric_example() -> None:
    """IOGP Guidance Note 7-2, 'Geographic/topocentric conversions' (EPSG method 9837): origin
    55 N 5 E 200 m; the point 53 48 33.82 N, 2 07 46.38 E, 73.0 m has U, V, W (east, north, up)
    = -189013.869, -128642.040, -4220.171 m (published to the millimetre)."""
    origin = GeoOrigin(55.0, 5.0, 200.0)
    lat, lon = _dms(53, 48, 33.82), _dms(2, 7, 46.38)
    e, n, u = origin.to_enu(lat, lon, 73.0)
    assert (e, n, u) == pytest.approx((-189013.869, -128642.040, -4220.171), abs=1e-3)
    la, lo, h = origin.to_geodetic(-189013.869, -128642.040, -4220.171)
    assert (la, lo) == pytest.approx((lat, lon), abs=1e-8)  # the mm rounding: < 1e-8 degrees
    assert h == pytest.approx(73.0, abs=1e-3)


def test_closed_form_points_on_the_ellipsoid() -> None:
    """From (0 N, 0 E, 0 m) the frame is east = +Y, north = +Z, up = +X of ECEF, so the points
    (0 N, 90 E) = ECEF (0, a, 0) and the north pole = ECEF (0, 0, b) have exact ENU coordinates."""
    o = GeoOrigin(0.0, 0.0, 0.0)
    assert o.to_enu(0.0, 90.0, 0.0) == pytest.approx((A, 0.0, -A), abs=1e-6)
    assert o.to_enu(90.0, 0.0, 0.0) == pytest.approx((0.0, B, -A), abs=1e-6)
    assert o.to_enu(0.0, 0.0, 123.0) == pytest.approx((0.0, 0.0, 123.0), abs=1e-9)
    lat, lon, h = o.to_geodetic(A, 0.0, -A)
    assert (lat, lon, h) == pytest.approx((0.0, 90.0, 0.0), abs=1e-9)


def _ecef(lat_deg: float, lon_deg: float, h: float) -> np.ndarray:
    """The textbook geodetic -> ECEF formula (closed form), independent of PROJ."""
    lat, lon = math.radians(lat_deg), math.radians(lon_deg)
    n = A / math.sqrt(1.0 - E2 * math.sin(lat) ** 2)
    return np.array(
        [
            (n + h) * math.cos(lat) * math.cos(lon),
            (n + h) * math.cos(lat) * math.sin(lon),
            (n * (1.0 - E2) + h) * math.sin(lat),
        ]
    )


def _enu_reference(o: GeoOrigin, lat: float, lon: float, h: float) -> np.ndarray:
    la, lo = math.radians(o.lat_deg), math.radians(o.lon_deg)
    sl, cl, so, co = math.sin(la), math.cos(la), math.sin(lo), math.cos(lo)
    rot = np.array([[-so, co, 0.0], [-sl * co, -sl * so, cl], [cl * co, cl * so, sl]])
    return rot @ (_ecef(lat, lon, h) - _ecef(o.lat_deg, o.lon_deg, o.alt_m))


ORIGINS = [
    GeoOrigin(41.98702, -93.63125, 300.0),
    GeoOrigin(-33.9, 151.2, 50.0),
    GeoOrigin(0.0, 179.999, 0.0),
    GeoOrigin(89.99, 10.0, 2000.0),
    GeoOrigin(-90.0, 0.0, 0.0),
    GeoOrigin(46.017, 7.75, 1673.0),
]


@pytest.mark.parametrize("origin", ORIGINS, ids=lambda o: f"{o.lat_deg},{o.lon_deg}")
def test_agrees_with_the_closed_form_and_round_trips(origin: GeoOrigin) -> None:
    rng = np.random.default_rng(7)
    for e, n, u in rng.uniform([-5000, -5000, -50], [5000, 5000, 500], size=(50, 3)):
        lat, lon, h = origin.to_geodetic(e, n, u)
        assert -90.0 <= lat <= 90.0 and -180.0 <= lon <= 180.0
        # forward again: back to the same metres (round trip, to 10 um: the inverse iterates),
        # and the closed form agrees
        assert origin.to_enu(lat, lon, h) == pytest.approx((e, n, u), abs=1e-5)
        assert _enu_reference(origin, lat, lon, h) == pytest.approx([e, n, u], abs=1e-5)


def test_frames_and_ints() -> None:
    assert enu_to_ned(1.0, 2.0, 3.0) == (2.0, 1.0, -3.0)
    assert ned_to_enu(*enu_to_ned(1.0, 2.0, 3.0)) == (1.0, 2.0, 3.0)
    o = GeoOrigin(45.0, 7.0)
    lat, lon, _ = o.to_geodetic(0, 100)  # ints in, floats out
    assert isinstance(lat, float) and lat > 45.0 and lon == pytest.approx(7.0, abs=1e-12)
    with pytest.raises(ValueError, match="lat_deg"):
        GeoOrigin(91.0, 0.0)
