"""The lawnmower baseline: lanes cover the field and stay on it, the planned pass releases its
total uniformly, and the equal-pesticide mission raises the pump cap to exactly what it needs."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from shapely.geometry import LineString, Point, Polygon, box

from cropduster.config import load_mission, loads_mission
from cropduster.guidance.lawnmower import (
    LaneLaw,
    Lawnmower,
    equal_pesticide,
    lawnmower_paths,
    plan_pass,
    swath_coverage,
    uniform_rates,
)
from cropduster.guidance.laws import SprayContext, make_spray_law
from cropduster.guidance.routes import route_inside

U_FIELD = Polygon([(0, 0), (1, 0), (1, 1), (0.7, 1), (0.7, 0.3), (0.3, 0.3), (0.3, 1), (0, 1)])
EX1 = Path(__file__).resolve().parents[2] / "missions" / "paper-example-1.toml"


@pytest.mark.parametrize(
    "poly,swath,count",
    [
        (box(0, 0, 1, 1), 0.1, 4),
        (box(0, 0, 120, 80), 7.0, 3),
        (Polygon([(0, 0), (2, 0), (2, 1), (1, 1), (1, 2), (0, 2)]), 0.15, 4),
        (Polygon([(0, 0), (3, 0.5), (2.5, 2.5), (0.3, 2)]), 0.2, 2),
    ],
)
def test_lawnmower_covers_field(poly: Polygon, swath: float, count: int) -> None:
    paths = lawnmower_paths(poly, swath, count)
    assert len(paths) == count
    assert swath_coverage(poly, paths, swath) >= 0.99
    # every waypoint lies in the field (lanes end on its boundary), and so does every leg of
    # the flown route, connections between lanes included
    grown = poly.buffer(1e-9)
    for p in paths:
        assert all(grown.contains(Point(q)) for q in p)
        route = route_inside(poly, p, 2.0, start=p[0], spray_speed=1.0, lanes=True)
        for a, b in zip(route.points[:-1], route.points[1:], strict=True):
            assert grown.covers(LineString([a, b]))
        lane_len = sum(np.linalg.norm(p[k + 1] - p[k]) for k in range(0, len(p), 2))
        assert route.spray_time == pytest.approx(lane_len / 1.0)


def test_lawnmower_lanes_on_a_u_field_are_joined_inside() -> None:
    """Lanes above the notch meet both arms: straight joins would cross the notch."""
    (path,) = lawnmower_paths(U_FIELD, 0.2, 1)
    straight = [LineString([a, b]) for a, b in zip(path[:-1], path[1:], strict=True)]
    assert not all(U_FIELD.buffer(1e-9).covers(s) for s in straight)  # the trap is there
    route = route_inside(U_FIELD, path, 2.0, spray_speed=0.5, lanes=True)
    grown = U_FIELD.buffer(1e-9)
    assert all(
        grown.covers(LineString([a, b])) for a, b in zip(route.points[:-1], route.points[1:], strict=True)
    )
    # dense samples of the reference are inside too, and the spray is off on connections
    for t in np.linspace(0, route.duration, 400):
        q = route.position(t)
        assert grown.covers(Point(q))
        if route.spraying(t):
            assert any(s.distance(Point(q)) < 1e-9 for s in straight[::2])


def _ctx(t: float, n: int) -> SprayContext:
    z = np.zeros((n, 2))
    return SprayContext(
        t=t,
        dt=0.01,
        positions=z,
        sensor_positions=z,
        readings=np.zeros(n),
        assignment=np.arange(n),
        payload_left=np.ones(n),
        max_rate=np.inf,
        footprint_radius=0.1,
    )


def test_the_pass_releases_its_total_uniformly_on_the_lanes_only() -> None:
    """Example I's 4 drones: rate x time on the lanes = the total (model units), the law gives
    that rate on a lane and nothing before control starts or on a connection."""
    m = load_mission(EX1)
    assert make_spray_law("lawnmower", {"total": 2.0}) == Lawnmower(total=2.0)
    lanes = plan_pass(m, 2.0)
    ts = float(m.field.time_scale_s)
    assert isinstance(lanes.law, LaneLaw)
    for route, rate in zip(lanes.routes, lanes.rates, strict=True):
        assert rate * route.spray_time / ts == pytest.approx(2.0, rel=1e-12)
    start = float(m.control.start_s) / ts
    assert np.all(lanes.law(_ctx(start / 2, 4)) == 0.0)  # control has not started
    i = max(range(4), key=lambda j: int(np.sum(lanes.routes[j].spray)))  # one with 2+ lanes
    r = lanes.routes[i]
    seg_t = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(r.points, axis=0), axis=1) / r.speeds)])
    on = int(np.flatnonzero(r.spray)[0])
    off = int(np.flatnonzero(~r.spray[on:])[0]) + on  # the first connection after a lane
    for k, want in ((on, lanes.rates[i]), (off, 0.0)):
        tau = 0.5 * (seg_t[k] + seg_t[k + 1])  # the middle of segment k
        assert lanes.law(_ctx(start + tau / ts, 4))[i] == want


def test_equal_pesticide_raises_the_cap_to_exactly_the_rate_needed() -> None:
    m = load_mission(EX1)
    per = 3.29961245158059  # Example I's CVT run, per drone
    need = uniform_rates(m, per)
    assert need.max() > m.vehicles.spray_max_rate  # the case worth testing
    mow = equal_pesticide(m, per)
    assert mow.control.law == "lawnmower" and mow.control.params["total"] == per
    assert mow.vehicles.spray_max_rate == need.max()
    np.testing.assert_array_equal(plan_pass(mow, per).rates, need)  # flies within the new cap
    back = loads_mission(mow.to_toml())  # its TOML tree says the same
    assert back.vehicles.spray_max_rate == need.max() and back.control.params["total"] == per
    # a total the pump manages: the cap stays; extra table values go into the same rebuild
    low = equal_pesticide(m, per / 10, also={"plan": {"tank": 1.5}})
    assert low.vehicles.spray_max_rate == m.vehicles.spray_max_rate and low.plan.tank == 1.5
