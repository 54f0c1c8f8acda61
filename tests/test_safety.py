"""Safety: geofence clamps to the nearest inside point; the spray gate's cut-off rules."""

from __future__ import annotations

import numpy as np
import pytest
from shapely.geometry import Point, Polygon, box

from cropduster.safety import ENCODING_GUARD_M, Geofence, SprayGate

L_SHAPE = Polygon([(0, 0), (20, 0), (20, 10), (10, 10), (10, 20), (0, 20)])


G = ENCODING_GUARD_M  # every clamp keeps this far inside, so degE7 rounding stays inside


def test_inside_goals_untouched_outside_goals_clamped_and_reported() -> None:
    fence = Geofence(box(0, 0, 100, 50))
    goals = np.array([[10.0, 10.0], [150.0, 25.0], [-5.0, -5.0], [50.0, 60.0]])
    clamped, report = fence.clamp(goals)
    np.testing.assert_allclose(clamped, [[10, 10], [100 - G, 25], [G, G], [50, 50 - G]], atol=1e-9)
    assert [c.index for c in report] == [1, 2, 3]
    assert report[0].distance_m == pytest.approx(50.0 + G)
    assert goals[1, 0] == 150.0  # input not mutated


def test_clamp_is_nearest_point_on_non_convex_field(rng: np.random.Generator) -> None:
    fence = Geofence(L_SHAPE)
    inner = L_SHAPE.buffer(-G)
    pts = rng.uniform(-5, 25, (300, 2))
    clamped, report = fence.clamp(pts)
    assert np.all(fence.contains(clamped))
    for c in report:
        # independent check: distance equals shapely's point-to-polygon distance
        assert c.distance_m == pytest.approx(inner.distance(Point(c.requested)), abs=1e-9)
    outside = ~np.array([inner.covers(Point(p)) for p in pts])
    assert sorted(c.index for c in report) == list(np.flatnonzero(outside))


def test_margin_keeps_clamped_goals_off_the_edge() -> None:
    fence = Geofence(box(0, 0, 100, 100), margin_m=1.0)
    clamped, report = fence.clamp(np.array([[200.0, 50.0], [0.5, 50.0]]))
    np.testing.assert_allclose(clamped, [[99.0 - G, 50.0], [1.0 + G, 50.0]], atol=1e-6)
    small = Geofence(box(0, 0, 10, 10))  # under 20 m across, the guard is 1e-3 x the size
    np.testing.assert_allclose(small.clamp(np.array([[20.0, 5.0]]))[0], [[9.99, 5.0]], atol=1e-9)
    assert len(report) == 2


def test_clamped_setpoints_stay_inside_after_degE7_encoding(rng: np.random.Generator) -> None:
    """A setpoint clamped onto the fence still lies inside the field once it travels as integer
    1e-7 degrees (SET_POSITION_TARGET_GLOBAL_INT) and is decoded by the vehicle."""
    from cropduster.geo import GeoOrigin, degE7

    origin = GeoOrigin(41.98702, -93.63125, 300.0)
    fence = Geofence(L_SHAPE)
    far = rng.uniform(-30, 50, (2000, 2))
    clamped, _ = fence.clamp(far)
    back = []
    for x, y in clamped:
        lat, lon, _ = origin.to_geodetic(float(x), float(y), 0.0)
        e, n, _ = origin.to_enu(degE7(lat) / 1e7, degE7(lon) / 1e7, 0.0)
        back.append((e, n))
    assert np.all(fence.contains(np.array(back)))


def test_spray_gate_rules() -> None:
    zone = box(40, 40, 60, 60)
    gate = SprayGate(Geofence(box(0, 0, 100, 100), no_spray=(zone,)), footprint_radius_m=5.0)
    pos = np.array(
        [
            [10.0, 10.0],  # fine
            [50.0, 50.0],  # inside the zone
            [36.0, 50.0],  # footprint (r=5) crosses into the zone (4 m away)
            [34.0, 50.0],  # 6 m away: clear
            [120.0, 10.0],  # outside the field
            [98.0, 50.0],  # footprint hangs 3 m past the field's edge: refused
            [20.0, 20.0],  # empty tank
            [30.0, 20.0],  # link lost
        ]
    )
    payload = np.array([1, 1, 1, 1, 1, 1, 0, 1], dtype=float)
    link = np.array([1, 1, 1, 1, 1, 1, 1, 0], dtype=bool)
    allowed = gate.allowed(pos, payload, link)
    assert allowed.tolist() == [True, False, False, True, False, False, False, False]
    assert gate.reasons(pos, payload, link)[5] == "footprint_off_field"
    # where the box's edge is a model boundary (the paper's examples) the overhang may be allowed
    lenient = SprayGate(Geofence(box(0, 0, 100, 100), no_spray=(zone,), overhang_m=3.0), 5.0)
    assert lenient.allowed(pos, payload, link)[5]
    assert not lenient.allowed(np.array([[99.5, 50.0]]), np.ones(1))[0]  # 4.5 m past: too far
    rates = gate.apply(np.full(8, 2.0), pos, payload, link)
    assert rates.tolist() == [2.0 if a else 0.0 for a in allowed]


L_UNIT = Polygon([(0, 0), (1, 0), (1, 0.4), (0.4, 0.4), (0.4, 1), (0, 1)])


@pytest.mark.parametrize("overhang", [0.0, 0.1], ids=["real-field", "model-edge"])
def test_spray_gate_refuses_footprints_that_leave_an_l_field(overhang, rng) -> None:
    """No deposit may land outside the L. With overhang 0 (a real field) the whole disc must be
    on it; with the paper's overhang the disc may hang past the bounding box's edges (the model
    clips it there) but never into the notch, which is inside the box."""
    gate = SprayGate(Geofence(L_UNIT, overhang_m=overhang), footprint_radius_m=0.1)
    fixed = np.array([[0.38, 0.38], [0.2, 0.2], [0.05, 0.5], [0.95, 0.05], [0.45, 0.33], [0.33, 0.45]])
    edge_ok = overhang >= 0.1
    assert gate.allowed(fixed, np.ones(6)).tolist() == [False, True, edge_ok, edge_ok, False, False]
    # independent truth: area of the disc (cut to the bbox where overhang is allowed) outside
    # the L, from a fine polygonal disc
    pts = rng.uniform(0, 1, (600, 2))
    pts = pts[[L_UNIT.covers(Point(p)) for p in pts]]
    allowed = gate.allowed(pts, np.ones(len(pts)))
    clip = box(*L_UNIT.bounds) if edge_ok else box(-1, -1, 2, 2)
    checked = 0
    for p, ok in zip(pts, allowed, strict=True):
        margin = abs(L_UNIT.exterior.distance(Point(p)) - 0.1)
        if margin < 1e-3:  # too close to call with a polygonal disc
            continue
        spill = Point(p).buffer(0.1, quad_segs=256).intersection(clip).difference(L_UNIT).area
        assert ok == (spill < 1e-12), p
        checked += 1
    assert checked > 300 and 0 < allowed.sum() < len(pts)


def test_bad_fence_rejected() -> None:
    with pytest.raises(ValueError, match="polygon"):
        Geofence(Polygon())
    with pytest.raises(ValueError, match="margin_m"):
        Geofence(box(0, 0, 1, 1), margin_m=-1.0)


# ---------------------------------------------------------------- the safety layer
from cropduster.controller_io import Commands, Event, EventKind, Observations  # noqa: E402
from cropduster.field import Grid  # noqa: E402
from cropduster.safety import DoseGuard, SafetyLayer, link_ok, pump_off_violations, separate  # noqa: E402

FIELD = box(0, 0, 100, 60)
ZONE = box(40, 20, 60, 40)


def test_setpoints_clamped_inside_the_shrunk_fence_and_outside_no_spray_zones(rng) -> None:
    fence = Geofence(FIELD, no_spray=(ZONE,), margin_m=2.0)
    pts = rng.uniform(-20, 120, (400, 2))
    out, report = fence.clamp(pts)
    allowed = FIELD.buffer(-2.0 - G).difference(ZONE.buffer(G))  # independent: zones grown by G too
    for p, q in zip(pts, out, strict=True):
        assert allowed.buffer(1e-9).covers(Point(q))
        assert not ZONE.contains(Point(q))
        # moved exactly as far as the allowed region is from the point (nearest point)
        assert np.hypot(*(q - p)) == pytest.approx(allowed.distance(Point(p)), abs=1e-9)
    moved = [i for i, p in enumerate(pts) if not allowed.covers(Point(p))]
    assert sorted(c.index for c in report) == moved
    assert any(ZONE.contains(Point(p)) for p in pts[moved])  # the hole was exercised


def test_separation_pushes_every_pair_apart_and_keeps_them_in_the_fence(rng) -> None:
    fence = Geofence(FIELD, no_spray=(ZONE,))
    for _ in range(20):
        centre = rng.uniform(5, 95, 2)
        pts = centre + rng.normal(0, 2.0, (6, 2))
        pts[0] = pts[1]  # two coincident
        pts, _ = fence.clamp(pts)
        corners = np.array([[2.0, 2.0], [98.0, 2.0], [2.0, 58.0], [98.0, 58.0]])
        far = corners[[np.argmax(np.hypot(*(corners - centre).T))]]  # alone: must not move
        allp = np.vstack([pts, far])
        got, moved, reached = separate(allp, 5.0, fence)
        d = np.hypot(*(got[:, None] - got[None]).transpose(2, 0, 1))
        np.fill_diagonal(d, np.inf)
        assert d.min() >= 5.0 * (1 - 1e-9) and reached == pytest.approx(d.min())
        assert all(fence.allowed_region.buffer(1e-9).covers(Point(p)) for p in got)
        np.testing.assert_array_equal(got[-1], far[0])
        assert 6 not in moved and {0, 1} <= set(moved)


def test_dose_guard_stops_a_hovering_drone_after_the_counted_number_of_steps() -> None:
    grid = Grid(20, 20)  # h = 0.05 on the unit square
    r, rate, dt, max_dose = 0.12, 2.0, 0.01, 5.0
    guard = DoseGuard(grid, max_dose, r)
    # independent truth: interior nodes within the disc around (0.5, 0.5), each of area h^2
    nodes = [
        (i, j) for i in range(21) for j in range(21) if (i * 0.05 - 0.5) ** 2 + (j * 0.05 - 0.5) ** 2 <= r * r
    ]
    per_step = rate * dt / (len(nodes) * 0.05**2)  # dose added at each covered node
    want = int(np.floor(max_dose / per_step + 1e-9))
    steps = 0
    for _ in range(10 * want):
        ok = guard.allowed(np.array([[0.5, 0.5]]), np.array([rate]), dt)
        if not ok[0]:
            break
        guard.record(np.array([[0.5, 0.5]]), np.array([rate]), dt)
        steps += 1
    assert steps == want > 3
    assert guard.dose.max() <= max_dose
    # a second drone somewhere fresh may still spray; one on the same spot may not
    ok = guard.allowed(np.array([[0.5, 0.5], [0.1, 0.9]]), np.array([rate, rate]), dt)
    assert ok.tolist() == [False, True]


def _layer(**kw) -> SafetyLayer:
    fence = Geofence(FIELD, no_spray=(ZONE,))
    return SafetyLayer(fence, SprayGate(fence, 5.0), lambda xy: np.asarray(xy) / 100.0, 0.01, **kw)


def _obs(pos, t_last, payload=None) -> Observations:
    pos = np.asarray(pos, dtype=float)
    n = len(pos)
    return Observations(
        pos, np.zeros((n, 2)), np.ones(n) if payload is None else payload, np.asarray(t_last, dtype=float)
    )


def _cmd(t, pos, rates, events=()) -> Commands:
    pos = np.asarray(pos, dtype=float)
    return Commands(t, pos.copy(), pos.copy(), np.zeros_like(pos), np.asarray(rates, float), tuple(events))


def test_spray_forced_off_on_link_loss_tank_zone_and_field_edge() -> None:
    layer = _layer(link_timeout_s=1.0)
    pos = [[10, 10], [20, 10], [30, 10], [50, 45], [36, 30], [90, 30]]
    # telemetry ages at t = 10: 0.5 s, exactly 1 s (still up), 1.01 s (lost)
    obs = _obs(pos, [9.5, 9.0, 8.99, 10, 10, 10], payload=np.array([1, 1, 1, 1, 1, 0.0]))
    assert link_ok(10.0, obs.last_telemetry_s, 1.0).tolist() == [True, True, False, True, True, True]
    out = layer.filter(_cmd(10.0, pos, np.full(6, 3.0)), obs)
    # [50, 45] is 5 m from the zone (footprint 5 touches it), [36, 30] 4 m, [90, 30] tank empty
    assert out.rates.tolist() == [3.0, 3.0, 0.0, 0.0, 0.0, 0.0]
    rules = {iv.vehicle: iv.rule for iv in out.interventions}
    assert rules == {2: "link_lost", 3: "no_spray_zone", 4: "no_spray_zone", 5: "tank_empty"}


def test_pump_off_is_inserted_before_every_stop_and_the_checker_finds_a_forgetful_stream() -> None:
    layer = _layer()
    pos = [[10, 10], [20, 10], [30, 10]]
    obs = _obs(pos, [0, 0, 0])
    stream = [_cmd(0.0, pos, [1.0, 1.0, 0.0])]
    # tick 2: a forgetful controller sends RTL to 0 (pumping) and LAND to 2 (pump already off),
    # and FAILSAFE to 1 after its own PUMP_OFF
    forgetful = _cmd(
        0.1,
        pos,
        [0.0, 0.0, 0.0],
        [
            Event(EventKind.RTL, 0),
            Event(EventKind.LAND, 2),
            Event(EventKind.PUMP_OFF, 1),
            Event(EventKind.FAILSAFE, 1),
        ],
    )
    stream.append(forgetful)
    assert pump_off_violations(stream) == [(0.1, 0, "rtl")]  # the checker catches it
    safe = [layer.filter(c, obs) for c in stream]
    assert pump_off_violations(safe) == []
    kinds = [(e.kind.value, e.vehicle) for e in safe[1].events]
    assert kinds[:2] == [("pump_off", 0), ("rtl", 0)] and ("pump_off", 2) not in kinds
    assert [iv.rule for iv in safe[1].interventions] == ["pump_off_before_stop"]
    # a drone sent home may not spray until it takes off again, whatever it is asked
    again = layer.filter(_cmd(0.2, pos, [2.0, 2.0, 2.0]), obs)
    assert again.rates.tolist() == [0.0, 0.0, 0.0]
    layer.filter(_cmd(0.3, pos, [0.0, 0.0, 0.0], [Event(EventKind.TAKEOFF, 0)]), obs)
    assert layer.filter(_cmd(0.4, pos, [2.0, 2.0, 2.0]), obs).rates.tolist() == [2.0, 0.0, 0.0]
    # spraying in the very tick of the stop is a violation too
    assert pump_off_violations(
        [_cmd(0.0, pos, [1.0, 0, 0], [Event(EventKind.PUMP_OFF, 0), Event(EventKind.RTL, 0)])]
    )
