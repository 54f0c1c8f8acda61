"""The closed loop on small missions: invariants, independence from units, safety in the loop."""

from __future__ import annotations

import json

import numpy as np
import pytest
import shapely
from shapely.geometry import Point, Polygon

from cropduster import coverage
from cropduster.config import Mission, loads_mission
from cropduster.errors import ConfigError
from cropduster.guidance.laws import SprayContext
from cropduster.scenario import build_field_model
from cropduster.simulation.closed_loop import GoalEvent, SampleEvent, SimOptions, StepEvent, evolve, simulate

SMALL = """
name = "small"
[field]
polygon_m = {poly}
scale_m = {s}
time_scale_s = {ts}
{no_spray}
[model]
alpha = {alpha}
diffusivity = 0.01
nx = 20
ny = 20
dt = 0.01
[model.boundary]
kind = "neumann"
flux = 0.0
[[sources]]
position_m = [{sx}, {sy}]
rate = "20*exp(-t)"
[sensors]
mesh = [9, 9]
noise_std = {noise}
period_s = {period}
[vehicles]
count = 2
initial_m = {init}
# the dry-tank cycle (RTL home when empty, no [refill]): these tests check the loop, its goal
# schedule and one tank each; the crew's refills at refill_below are tests/test_refills*.py's
refill_below = 0
kp = {kp}
kv = {kv}
max_speed_m_s = {vmax}
max_accel_m_s2 = {amax}
spray_max_rate = 3.0
payload = 4.0
footprint_radius_m = {fp}
spray_overhang_m = {fp}  # a model domain: its box edge is no neighbour's land
[control]
law = "{law}"
params = {params}
start_s = {start}
goal_period_s = {gp}
swath_m = {swath}
coverage = "{coverage}"
estimator = "readings"
initial_radius_m = 0.05
delta_r_m = 0.02
[run]
t_end_s = {t_end}
outputs = ["summary.json"]
"""


def _small_values(scale: float = 1.0, ts: float = 1.0) -> dict:
    s, t = scale, ts
    return dict(
        poly=json.dumps([[0, 0], [s, 0], [s, s], [0, s]]),
        s=s,
        ts=t,
        no_spray="",
        alpha=0.8,
        sx=0.8 * s,
        sy=0.2 * s,
        noise=0.0,
        period=0.05 * t,
        init=json.dumps([[0.3 * s, 0.3 * s], [0.6 * s, 0.6 * s]]),
        kp=6.0 / t**2,
        kv=1.0 / t,
        vmax=2.0 * s / t,
        amax=10.0 * s / t**2,
        fp=0.1 * s,
        law="original",
        params="{ k = 0.5 }",
        start=0.2 * t,
        gp=0.1 * t,
        swath=0.2 * s,
        t_end=1.5 * t,
        coverage="centralized",
    )


def small(scale: float = 1.0, ts: float = 1.0, sets: tuple[str, ...] = (), **kw) -> Mission:
    """A 1.5-model-time mission; every SI number scaled so the model problem is the same."""
    return loads_mission(SMALL.format(**{**_small_values(scale, ts), **kw}), overrides=sets)


def test_uncontrolled_total_is_the_sum_of_truth_samples() -> None:
    m = small()
    res = simulate(m, SimOptions(control=False, frames=0))
    ref = build_field_model(m)
    pts = m.field.to_model(m.sensors.positions_m)
    want = [float(np.sum(ref.sample(pts)))]
    while ref.t < 1.5 - 0.005:
        for _ in range(5):  # period 0.05 = 5 steps of 0.01
            ref.step()
        want.append(float(np.sum(ref.sample(pts))))
    np.testing.assert_allclose(res.total, want, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(res.t, 0.05 * np.arange(len(want)), atol=1e-9)
    assert np.all(res.sprayed == 0) and np.all(res.killed == 0)


@pytest.mark.parametrize(
    "sets", [(), ("vehicles.payload=0.5", "vehicles.spray_max_rate=4", "control.params.k=100")]
)
def test_invariants_in_the_loop(sets: tuple[str, ...]) -> None:
    """Density >= 0, tank >= 0, released <= payload, killed <= released; with a small tank and
    a greedy law (the review's case) the tanks run dry: exactly the payload is released."""
    m = small(sets=sets)
    payload0 = m.vehicles.payload
    released = np.zeros(2)
    killed = np.zeros(2)
    first = None
    goals = 0
    replans = []  # goal updates off the schedule: a dry drone left the coverage that tick
    left_at = set()
    excluded = []
    for ev in evolve(m, SimOptions()):
        first = first or ev
        if isinstance(ev, StepEvent):
            # density never negative (the spectral solve leaves ~1e-15 round-off far from sprays)
            assert ev.values.min() >= -1e-12 * max(1.0, float(ev.values.max()))
            assert np.all(ev.payload_left >= 0.0)  # payload never negative
            assert np.all(ev.removed <= ev.rates * m.model.dt * (1 + 1e-9) + 1e-15)
            released += ev.rates * m.model.dt
            killed += ev.removed
            left = ev.payload_left
            assert np.all(released <= payload0 * (1 + 1e-12))  # never more than the tank
            for a in ev.actions:
                if a.kind == "exclude":
                    left_at.add(round(ev.t - m.model.dt, 9))
                    excluded.append(a.vehicle)
        elif isinstance(ev, GoalEvent):
            assert ev.t >= 0.2 - 1e-9
            k = (ev.t - 0.2) / 0.1
            if abs(k - round(k)) < 1e-6:
                goals += 1
            else:
                replans.append(round(ev.t, 9))
    assert isinstance(first, SampleEvent) and first.t == 0.0
    assert goals == 13  # t = 0.2, 0.3, ..., 1.4
    assert set(replans) <= left_at and bool(replans) == bool(sets)
    assert sorted(excluded) == ([0, 1] if sets else [])  # each dry drone left once
    assert np.all(killed <= released * (1 + 1e-9)) and killed.sum() > 0
    if sets:
        np.testing.assert_allclose(released, payload0, rtol=1e-12)  # both tanks ran dry
        np.testing.assert_allclose(left, 0.0, atol=1e-12)
        assert np.all(killed < released)  # stripped footprints: some pesticide killed nothing
    res = simulate(m, SimOptions(frames=0))
    np.testing.assert_allclose(res.sprayed, released, rtol=1e-12)
    np.testing.assert_allclose(res.killed, killed, rtol=1e-12)


def test_events_carry_their_own_arrays() -> None:
    steps = [ev for ev in evolve(small(), SimOptions()) if isinstance(ev, StepEvent)]
    a, b = steps[30], steps[-1]
    assert not np.array_equal(a.values, b.values)
    assert not np.array_equal(a.positions_m, b.positions_m)
    assert not np.shares_memory(a.values, b.values)
    assert not np.shares_memory(a.velocities_m_s, b.velocities_m_s)


def test_control_reduces_pest_and_summary_is_json() -> None:
    m = small()
    on = simulate(m, SimOptions(frames=3))
    off = simulate(m, SimOptions(control=False, frames=0))
    assert on.amount[-1] < 0.9 * off.amount[-1]
    s = json.loads(json.dumps(on.summary()))
    for key in (
        "t",
        "total",
        "amount",
        "peak",
        "peak_t",
        "final",
        "final_over_peak",
        "sprayed",
        "killed",
        "vehicles",
    ):
        assert key in s
    assert len(s["vehicles"]) == 2 and len(s["vehicles"][0]["gx"]) == len(s["goal_t"]) == 13
    assert len(s["sprayed"]) == len(s["killed"]) == len(s["sensors_read"]) == 2
    # centralized: every drone reads all 81 sensors in every Lloyd iteration of every update
    assert s["sensors_read"][0] == s["sensors_read"][1] and s["sensors_read"][0] % 81 == 0
    assert s["sensors_read"][0] >= 13 * 81 and s["sensors_read_total"] == sum(s["sensors_read"])
    assert s["peak"] == max(s["total"]) and s["final"] == s["total"][-1]
    assert len(on.frames) == 3 and len(on.snapshots) == 6


def test_units_do_not_change_the_model_problem() -> None:
    """A 200 m field with 10 s per model time unit is the same problem as the unit square."""
    a = simulate(small(), SimOptions(frames=0))
    b = simulate(small(scale=200.0, ts=10.0), SimOptions(frames=0))
    np.testing.assert_allclose(b.t, 10.0 * a.t, rtol=1e-12)
    np.testing.assert_allclose(b.total, a.total, rtol=1e-6, atol=1e-9)
    np.testing.assert_allclose(b.sprayed, a.sprayed, rtol=1e-6)
    np.testing.assert_allclose(b.killed, a.killed, rtol=1e-6)
    np.testing.assert_allclose(b.goals_m, 200.0 * a.goals_m, rtol=1e-6, atol=1e-6)


def test_controller_sees_only_noisy_readings_and_seed_reproduces() -> None:
    m = small(noise=0.5)
    seen: list[np.ndarray] = []

    def spy(ctx: SprayContext) -> np.ndarray:
        seen.append(ctx.readings.copy())
        return np.zeros(len(ctx.positions))

    truth_seen = []
    readings = None
    for ev in evolve(m, SimOptions(law=spy, seed=3)):
        if isinstance(ev, SampleEvent):
            readings = ev.readings
        if isinstance(ev, StepEvent) and seen and readings is not None:
            np.testing.assert_array_equal(seen[-1], readings)
            truth_seen.append(readings)
    assert seen, "the custom law was never called"
    a = simulate(m, SimOptions(seed=3, frames=0))
    b = simulate(m, SimOptions(seed=3, frames=0))
    c = simulate(m, SimOptions(seed=4, frames=0))
    np.testing.assert_array_equal(a.total, b.total)
    assert not np.array_equal(a.total, c.total)


def test_no_spray_zone_and_geofence_in_the_loop() -> None:
    zone = [[0.7, 0.0], [1.0, 0.0], [1.0, 0.4], [0.7, 0.4]]
    m = small(no_spray=f"no_spray_m = [{json.dumps(zone)}]")
    zone_poly = Polygon(zone)
    sprayed_any = False
    for ev in evolve(m, SimOptions()):
        if isinstance(ev, StepEvent):
            for p, r in zip(ev.spray_positions_m, ev.rates, strict=True):
                if r > 0:
                    sprayed_any = True
                    # footprint (0.1) clear of the zone around the source
                    assert zone_poly.distance(Point(p)) > 0.1
        if isinstance(ev, GoalEvent):
            assert all(m.field.polygon.covers(Point(g)) for g in ev.goals_m)
    assert sprayed_any


L_POLY = json.dumps([[0, 0], [1, 0], [1, 0.4], [0.4, 0.4], [0.4, 1], [0, 1]])


def test_goals_and_vehicles_stay_in_a_non_convex_field() -> None:
    m = small(poly=L_POLY, sx=0.8, sy=0.2, init=json.dumps([[0.2, 0.2], [0.2, 0.8]]))
    grown = m.field.polygon.buffer(1e-9)
    bbox = shapely.box(*m.field.polygon.bounds)
    notch = bbox.difference(m.field.polygon)
    fenced = sprays = near_notch = 0
    for ev in evolve(m, SimOptions()):
        if isinstance(ev, GoalEvent):
            assert all(grown.covers(Point(g)) for g in ev.goals_m)
        if isinstance(ev, StepEvent):
            assert all(grown.covers(Point(p)) for p in ev.positions_m)
            fenced += len(ev.fenced)
            for p, r in zip(ev.spray_positions_m, ev.rates, strict=True):
                if r > 0:  # the footprint (0.1), cut to the bounding box, is on the field
                    spill = Point(p).buffer(0.1, quad_segs=64).intersection(bbox)
                    assert spill.difference(m.field.polygon).area < 1e-4 * spill.area
                    sprays += 1
                elif m.field.polygon.covers(Point(p)) and ev.payload_left.min() > 0:
                    near_notch += bool(Point(p).distance(notch) < 0.1)
    assert fenced > 0, "the drone never tried to cut the notch: the test proved nothing"
    assert sprays > 0 and near_notch > 0, "the gate never had to refuse: proved nothing"


U_POLY = json.dumps([[0, 0], [1, 0], [1, 1], [0.7, 1], [0.7, 0.3], [0.3, 0.3], [0.3, 1], [0, 1]])


@pytest.mark.parametrize("total", [None, 0.5])
def test_lawnmower_flies_lanes_at_a_uniform_rate(total: float | None) -> None:
    params = "{}" if total is None else f"{{ total = {total} }}"
    # lanes (3 m for the upper drone) flown in 3.7 s at ~0.8 m/s; stiff enough dynamics to
    # track them (lag kv*u/kp ~ 0.09 m, turns ~6 m/s^2 < the 10 m/s^2 limit)
    m = small(law="lawnmower", params=params, vmax=5.0, t_end=4.0, kp=36.0, kv=4.0)
    rates, sprayed_at = [], []
    prev = None
    for ev in evolve(m, SimOptions()):
        if isinstance(ev, StepEvent):
            assert np.all(np.linalg.norm(ev.velocities_m_s, axis=1) <= 5.0 + 1e-9)
            if prev is not None:  # flown through Dynamics: the acceleration limit holds
                acc = np.linalg.norm(ev.velocities_m_s - prev, axis=1) / m.model.dt
                ok = np.ones(2, dtype=bool)
                ok[list(ev.fenced)] = False  # a fence clamp is a wall (reported)
                assert np.all(acc[ok] <= 10.0 * (1 + 1e-9))
            prev = ev.velocities_m_s
            rates.append(ev.rates.copy())
            sprayed_at.append(ev.spray_positions_m[ev.rates > 0])
    r = np.array(rates)
    planned = m.vehicles.payload if total is None else total
    for i in range(2):
        on = r[:, i][r[:, i] > 0]
        assert len(on) > 10
        np.testing.assert_allclose(on, on[0])  # uniform while spraying
        # the whole planned amount is released over the pass (to one step's worth)
        assert on.sum() * m.model.dt == pytest.approx(planned, abs=on[0] * m.model.dt * 1.01)
    # the sprayed track covers the field with its swath (0.2), less the lane-end turns the
    # tracking dynamics round off (measured 0.92; the teleporting reference covered 0.98)
    pts = np.vstack(sprayed_at)
    cover = shapely.union_all([Point(p).buffer(0.1) for p in pts])
    assert cover.intersection(m.field.polygon).area / m.field.polygon.area >= 0.9


def test_lawnmower_and_prescribed_paths_stay_inside_a_u_field() -> None:
    """The review's U field: lanes above the notch and a prescribed path across it would cut
    through the notch in straight lines; every recorded position must be on the field."""
    grown = json.loads(U_POLY)
    poly = Polygon(grown).buffer(1e-9)
    init = json.dumps([[0.15, 0.15], [0.85, 0.15]])
    mow = small(
        poly=U_POLY,
        init=init,
        law="lawnmower",
        params="{ total = 0.5 }",
        vmax=5.0,
        t_end=4.0,
        kp=36.0,
        kv=4.0,
    )
    across = (
        'control.motion="path"',
        "vehicles.paths_m=[[[0.15, 0.9], [0.85, 0.9]], [[0.85, 0.9], [0.15, 0.9]]]",
    )
    path = small(poly=U_POLY, init=init, sets=across, kp=100.0, kv=10.0, t_end=3.0)
    for m in (mow, path):
        steps = [ev for ev in evolve(m, SimOptions()) if isinstance(ev, StepEvent)]
        pos = np.array([ev.positions_m for ev in steps])
        assert all(poly.covers(Point(p)) for p in pos.reshape(-1, 2))
        step = np.linalg.norm(pos[1:] - pos[:-1], axis=2)
        assert np.all(step <= m.vehicles.max_speed_m_s * 0.01 * (1 + 1e-9))
    # the prescribed path was really flown: each vehicle reached the far arm's waypoint
    np.testing.assert_allclose(pos[-1], [[0.85, 0.9], [0.15, 0.9]], atol=0.02)
    mid = np.abs(pos[:, 0, 0] - 0.5) < 0.05  # ... crossing the middle below the notch
    assert np.any(mid) and np.all(pos[mid, 0, 1] <= 0.3 + 1e-9)


def test_lawnmower_never_silently_clipped() -> None:
    with pytest.raises(ConfigError, match="control.params.total.*spray_max_rate"):
        evolve(
            small(law="lawnmower", params="{ total = 2.0 }", vmax=5.0, sets=("vehicles.spray_max_rate=1.0",))
        )
    with pytest.raises(ConfigError, match="control.params.total.*payload"):
        evolve(small(law="lawnmower", params="{ total = 5.0 }", vmax=5.0))
    with pytest.raises(ConfigError, match="run.t_end_s.*lawnmower pass"):
        evolve(small(law="lawnmower", params="{ total = 0.5 }", vmax=0.5))


@pytest.mark.parametrize(
    "params,key",
    [
        ('{ k = "a" }', "control.params.k"),
        ("{ gain = 1 }", "control.params.gain"),
        ("{ k = -1 }", "control.params.k"),
    ],
)
def test_bad_law_params_fail_before_the_first_step(params: str, key: str) -> None:
    m = small(params=params)
    with pytest.raises(ConfigError, match=key.replace(".", r"\.")) as info:
        evolve(m)  # no next(): the error is raised when the loop is set up
    assert info.value.key == key
    with pytest.raises(ConfigError, match="control.params.total"):
        evolve(small(law="lawnmower", params="{ total = -1 }"))


def test_distributed_coverage_reaches_the_centralized_goals() -> None:
    central = simulate(small(), SimOptions(frames=0))
    dist = simulate(small(coverage="distributed"), SimOptions(frames=0))
    np.testing.assert_allclose(dist.goals_m, central.goals_m, atol=1e-6)
    np.testing.assert_allclose(dist.total, central.total, rtol=1e-9)
    # R_i must exceed twice the farthest sensor of a half-field cell: no saving with 2 drones
    assert np.all(dist.sensors_read > 0) and np.all(dist.sensors_read <= central.sensors_read)


def test_radius_rule_reaches_the_distributed_coverage(monkeypatch) -> None:
    """control.radius_rule reaches the distributed Lloyd run that Coverage calls (spied on in
    cropduster.coverage.goals, where Coverage looks it up)."""
    from cropduster.coverage import goals

    seen = []
    real = goals.distributed_lloyd

    def spy(*args, **kw):
        seen.append(kw["rule"])
        return real(*args, **kw)

    monkeypatch.setattr(goals, "distributed_lloyd", spy)
    simulate(
        small(coverage="distributed", sets=("control.radius_rule=paper",), t_end=0.4), SimOptions(frames=0)
    )
    assert seen and set(seen) == {"paper"}


def test_centroid_goals_are_one_lloyd_update() -> None:
    m = small()
    readings = None
    for ev in evolve(m, SimOptions(goal="centroid")):
        if isinstance(ev, SampleEvent):
            readings = ev.readings
        if isinstance(ev, GoalEvent):
            want = coverage.cell_centroids(
                m.sensors.positions_m, readings, ev.positions_m, region=m.field.polygon
            )
            np.testing.assert_allclose(ev.goals_m, want, atol=1e-12)
            break
    with pytest.raises(ValueError, match="goal"):
        SimOptions(goal="nearest")


def test_proportional_law_and_collocated_sensors_in_the_loop() -> None:
    off = simulate(small(), SimOptions(control=False, frames=0))
    prop = simulate(small(law="proportional", params="{ k = 20.0 }"), SimOptions(frames=0))
    assert prop.law == "proportional" and prop.sprayed.sum() > 0
    assert prop.amount[-1] < 0.95 * off.amount[-1]
    m = loads_mission(
        SMALL.format(**{**_small_values(), "noise": 0.0}).replace(
            "[vehicles]", "collocated = true\n[vehicles]"
        )
    )
    assert m.sensors.collocated
    col = simulate(m, SimOptions(frames=0))
    assert col.sprayed.sum() > 0 and np.all(col.sprayed <= m.vehicles.payload * (1 + 1e-12))
