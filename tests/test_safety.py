"""Safety: geofence clamps to the nearest inside point; the spray gate's cut-off rules."""

from __future__ import annotations

import numpy as np
import pytest
from shapely.geometry import Point, Polygon, box

from cropduster.safety import Geofence, SprayGate

L_SHAPE = Polygon([(0, 0), (20, 0), (20, 10), (10, 10), (10, 20), (0, 20)])


def test_inside_goals_untouched_outside_goals_clamped_and_reported() -> None:
    fence = Geofence(box(0, 0, 100, 50))
    goals = np.array([[10.0, 10.0], [150.0, 25.0], [-5.0, -5.0], [50.0, 60.0]])
    clamped, report = fence.clamp(goals)
    np.testing.assert_allclose(clamped, [[10, 10], [100, 25], [0, 0], [50, 50]], atol=1e-9)
    assert [c.index for c in report] == [1, 2, 3]
    assert report[0].distance_m == pytest.approx(50.0)
    assert goals[1, 0] == 150.0  # input not mutated


def test_clamp_is_nearest_point_on_non_convex_field(rng: np.random.Generator) -> None:
    fence = Geofence(L_SHAPE)
    pts = rng.uniform(-5, 25, (300, 2))
    clamped, report = fence.clamp(pts)
    assert np.all(fence.contains(clamped))
    for c in report:
        # independent check: distance equals shapely's point-to-polygon distance
        assert c.distance_m == pytest.approx(L_SHAPE.distance(Point(c.requested)), abs=1e-9)
    outside = ~np.array([L_SHAPE.covers(Point(p)) for p in pts])
    assert sorted(c.index for c in report) == list(np.flatnonzero(outside))


def test_margin_keeps_clamped_goals_off_the_edge() -> None:
    fence = Geofence(box(0, 0, 10, 10), margin_m=1.0)
    clamped, report = fence.clamp(np.array([[20.0, 5.0], [0.5, 5.0]]))
    np.testing.assert_allclose(clamped, [[9.0, 5.0], [1.0, 5.0]], atol=1e-6)
    assert len(report) == 2


def test_spray_gate_rules() -> None:
    zone = box(40, 40, 60, 60)
    gate = SprayGate(Geofence(box(0, 0, 100, 100), no_spray=(zone,)), footprint_radius_m=5.0)
    pos = np.array([
        [10.0, 10.0],   # fine
        [50.0, 50.0],   # inside the zone
        [36.0, 50.0],   # footprint (r=5) crosses into the zone (4 m away)
        [34.0, 50.0],   # 6 m away: clear
        [120.0, 10.0],  # outside the field
        [98.0, 50.0],   # footprint overhangs the bounding box: allowed (deposit clipped)
        [20.0, 20.0],   # empty tank
        [30.0, 20.0],   # link lost
    ])
    payload = np.array([1, 1, 1, 1, 1, 1, 0, 1], dtype=float)
    link = np.array([1, 1, 1, 1, 1, 1, 1, 0], dtype=bool)
    allowed = gate.allowed(pos, payload, link)
    assert allowed.tolist() == [True, False, False, True, False, True, False, False]
    rates = gate.apply(np.full(8, 2.0), pos, payload, link)
    assert rates.tolist() == [2.0 if a else 0.0 for a in allowed]


L_UNIT = Polygon([(0, 0), (1, 0), (1, 0.4), (0.4, 0.4), (0.4, 1), (0, 1)])


def test_spray_gate_refuses_footprints_that_leave_an_l_field(rng: np.random.Generator) -> None:
    """The field model covers the bounding box: a disc may hang over its edges (clipped
    there), but any deposit inside the box and outside the L would land off the field."""
    gate = SprayGate(Geofence(L_UNIT), footprint_radius_m=0.1)
    fixed = np.array([[0.38, 0.38], [0.2, 0.2], [0.05, 0.5], [0.95, 0.05], [0.45, 0.33],
                      [0.33, 0.45]])
    assert gate.allowed(fixed, np.ones(6)).tolist() == [False, True, True, True, False, False]
    # independent truth: area of (disc n bbox) outside the L, from a fine polygonal disc
    pts = rng.uniform(0, 1, (600, 2))
    pts = pts[[L_UNIT.covers(Point(p)) for p in pts]]
    allowed = gate.allowed(pts, np.ones(len(pts)))
    bbox = box(*L_UNIT.bounds)
    checked = 0
    for p, ok in zip(pts, allowed, strict=True):
        margin = abs(L_UNIT.exterior.distance(Point(p)) - 0.1)
        if margin < 1e-3:  # too close to call with a polygonal disc
            continue
        spill = Point(p).buffer(0.1, quad_segs=256).intersection(bbox).difference(L_UNIT).area
        assert ok == (spill < 1e-12), p
        checked += 1
    assert checked > 300 and 0 < allowed.sum() < len(pts)


def test_bad_fence_rejected() -> None:
    with pytest.raises(ValueError, match="polygon"):
        Geofence(Polygon())
    with pytest.raises(ValueError, match="margin_m"):
        Geofence(box(0, 0, 1, 1), margin_m=-1.0)
