"""The degE7 encoding guard around no-spray zones, and a zone set that leaves nothing to spray.

A setpoint travels as integer 1e-7 degrees: a point the safety layer clamps exactly onto a
zone's edge lands up to 0.8 cm inside the zone once rounded. The guard grows the zones as it
shrinks the field, so every clamped setpoint, encoded and decoded as the link does, stays out.
"""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest
from shapely.geometry import Point, Polygon

from cropduster.config import load_mission
from cropduster.errors import ConfigError
from cropduster.geo import GeoOrigin, degE7, from_degE7
from cropduster.safety import Geofence
from tests.service_helpers import FIELD, NO_SPRAY, ORIGIN, write_mission


def _rounded(o: GeoOrigin, x: float, y: float) -> Point:
    """(x, y) as the link sends it (lat/lon in integer 1e-7 degrees) and back in field metres."""
    lat, lon, _ = o.to_geodetic(x, y, 0.0)
    bx, by, _ = o.to_enu(from_degE7(degE7(lat)), from_degE7(degE7(lon)), o.alt_m)
    return Point(bx, by)


def test_setpoints_clamped_out_of_a_zone_stay_out_once_encoded_as_degE7():
    field, zone = Polygon(FIELD), Polygon(NO_SPRAY)
    fence = Geofence(field, (zone,), margin_m=3.0)
    o = GeoOrigin(*ORIGIN)
    xs, ys = np.meshgrid(np.linspace(40.5, 59.5, 39), np.linspace(55.5, 74.5, 39))
    inside = np.column_stack([xs.ravel(), ys.ravel()])
    clamped, clamps = fence.clamp(inside)
    assert len(clamps) == len(inside)
    depth = [zone.exterior.distance(p) for p in (_rounded(o, x, y) for x, y in clamped) if zone.covers(p)]
    assert not depth, (
        f"{len(depth)} of {len(inside)} setpoints land inside the zone, up to {max(depth) * 1e3:.1f} mm"
    )


def test_a_no_spray_zone_covering_the_whole_field_is_refused_at_load(tmp_path):
    mp = write_mission(tmp_path)
    whole = [[-5.0, -5.0], [125.0, -5.0], [125.0, 95.0], [-5.0, 95.0]]
    mp.write_text(mp.read_text().replace(f"no_spray_m = [{NO_SPRAY}]", f"no_spray_m = [{NO_SPRAY}, {whole}]"))
    with pytest.raises(ConfigError, match="cover the whole field"):
        load_mission(mp)
    r = subprocess.run(
        [sys.executable, "-m", "cropduster", "simulate", str(mp), "--out", str(tmp_path / "out")],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert r.returncode == 2, r.stderr[-2000:]
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "field.no_spray" in lines[0] and "whole field" in lines[0], r.stderr
    assert not (tmp_path / "out").exists() or not any((tmp_path / "out").iterdir())
