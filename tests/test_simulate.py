"""The closed loop on small missions: invariants, independence from units, safety in the loop."""

from __future__ import annotations

import json

import numpy as np
import pytest
import shapely
from shapely.geometry import Point, Polygon

from cropduster.config import loads_mission
from cropduster.guidance import SprayContext
from cropduster.scenario import build_field_model
from cropduster.simulate import GoalEvent, SampleEvent, SimOptions, StepEvent, evolve, simulate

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
kp = {kp}
kv = {kv}
max_speed_m_s = {vmax}
max_accel_m_s2 = {amax}
spray_max_rate = 3.0
payload = 2.0
footprint_radius_m = {fp}
[control]
law = "{law}"
params = {params}
start_t = {start}
goal_period = {gp}
swath_m = {swath}
coverage = "{coverage}"
initial_radius = 0.05
delta_r = 0.02
[run]
t_end = {t_end}
outputs = ["summary.json"]
"""


def _small_values(scale: float = 1.0, ts: float = 1.0) -> dict:
    s, t = scale, ts
    return dict(
        poly=json.dumps([[0, 0], [s, 0], [s, s], [0, s]]), s=s, ts=t, no_spray="",
        alpha=0.8, sx=0.8 * s, sy=0.2 * s, noise=0.0, period=0.05 * t,
        init=json.dumps([[0.3 * s, 0.3 * s], [0.6 * s, 0.6 * s]]),
        kp=6.0 / t**2, kv=1.0 / t, vmax=2.0 * s / t, amax=10.0 * s / t**2, fp=0.1 * s,
        law="original", params="{ k = 0.5 }", start=0.2 * t, gp=0.1 * t, swath=0.2 * s,
        t_end=1.5 * t, coverage="centralized",
    )


def small(scale: float = 1.0, ts: float = 1.0, **kw) -> object:
    """A 1.5-model-time mission; every SI number scaled so the model problem is the same."""
    return loads_mission(SMALL.format(**{**_small_values(scale, ts), **kw}))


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
    assert np.all(res.sprayed == 0)


def test_invariants_in_the_loop() -> None:
    m = small()
    payload0 = m.vehicles.payload
    sprayed = np.zeros(2)
    first = None
    goals = 0
    for ev in evolve(m, SimOptions()):
        first = first or ev
        if isinstance(ev, StepEvent):
            # density never negative (the spectral solve leaves ~1e-15 round-off far from sprays)
            assert ev.values.min() >= -1e-12 * max(1.0, float(ev.values.max()))
            assert np.all(ev.payload_left >= 0.0)  # payload never negative
            assert np.all(ev.removed <= ev.rates * m.model.dt * (1 + 1e-9) + 1e-15)
            sprayed += ev.removed
            np.testing.assert_allclose(ev.payload_left, payload0 - sprayed, atol=1e-12)
        elif isinstance(ev, GoalEvent):
            assert ev.t >= 0.2 - 1e-9
            goals += 1
    assert isinstance(first, SampleEvent) and first.t == 0.0
    assert goals == 13  # t = 0.2, 0.3, ..., 1.4
    assert np.all(sprayed <= payload0 + 1e-12) and sprayed.sum() > 0


def test_control_reduces_pest_and_summary_is_json() -> None:
    m = small()
    on = simulate(m, SimOptions(frames=3))
    off = simulate(m, SimOptions(control=False, frames=0))
    assert on.amount[-1] < 0.9 * off.amount[-1]
    s = json.loads(json.dumps(on.summary()))
    for key in ("t", "total", "amount", "peak", "peak_t", "final", "final_over_peak", "sprayed",
                "vehicles"):
        assert key in s
    assert len(s["vehicles"]) == 2 and len(s["vehicles"][0]["gx"]) == len(s["goal_t"]) == 13
    assert s["peak"] == max(s["total"]) and s["final"] == s["total"][-1]
    assert len(on.frames) == 3 and len(on.snapshots) == 6


def test_units_do_not_change_the_model_problem() -> None:
    """A 200 m field with 10 s per model time unit is the same problem as the unit square."""
    a = simulate(small(), SimOptions(frames=0))
    b = simulate(small(scale=200.0, ts=10.0), SimOptions(frames=0))
    np.testing.assert_allclose(b.t, 10.0 * a.t, rtol=1e-12)
    np.testing.assert_allclose(b.total, a.total, rtol=1e-6, atol=1e-9)
    np.testing.assert_allclose(b.sprayed, a.sprayed, rtol=1e-6)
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
    fenced = 0
    for ev in evolve(m, SimOptions()):
        if isinstance(ev, GoalEvent):
            assert all(grown.covers(Point(g)) for g in ev.goals_m)
        if isinstance(ev, StepEvent):
            assert all(grown.covers(Point(p)) for p in ev.positions_m)
            fenced += len(ev.fenced)
    assert fenced > 0, "the drone never tried to cut the notch: the test proved nothing"


@pytest.mark.parametrize("total", [None, 0.5])
def test_lawnmower_flies_lanes_at_a_uniform_rate(total: float | None) -> None:
    params = "{}" if total is None else f"{{ total = {total} }}"
    m = small(law="lawnmower", params=params, vmax=5.0)  # the pass fits before t_end
    rates, sprayed_at = [], []
    for ev in evolve(m, SimOptions()):
        if isinstance(ev, StepEvent):
            assert np.all(np.linalg.norm(ev.velocities_m_s, axis=1) <= 5.0 + 1e-9)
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
    # the sprayed track covers the field with its swath (0.2)
    pts = np.vstack(sprayed_at)
    cover = shapely.union_all([Point(p).buffer(0.1) for p in pts])
    assert cover.intersection(m.field.polygon).area / m.field.polygon.area >= 0.98


def test_distributed_coverage_reaches_the_centralized_goals() -> None:
    central = simulate(small(), SimOptions(frames=0))
    dist = simulate(small(coverage="distributed"), SimOptions(frames=0))
    np.testing.assert_allclose(dist.goals_m, central.goals_m, atol=1e-6)
    np.testing.assert_allclose(dist.total, central.total, rtol=1e-9)
    # R_i must exceed twice the farthest sensor of a half-field cell: no saving with 2 drones
    assert 0 < dist.sensors_read <= central.sensors_read


def test_centroid_goals_are_one_lloyd_update() -> None:
    from cropduster.coverage import cell_centroids

    m = small()
    readings = None
    for ev in evolve(m, SimOptions(goal="centroid")):
        if isinstance(ev, SampleEvent):
            readings = ev.readings
        if isinstance(ev, GoalEvent):
            want = cell_centroids(m.sensors.positions_m, readings, ev.positions_m,
                                  region=m.field.polygon)
            np.testing.assert_allclose(ev.goals_m, want, atol=1e-12)
            break
    with pytest.raises(ValueError, match="goal"):
        SimOptions(goal="nearest")


def test_proportional_law_and_collocated_sensors_in_the_loop() -> None:
    off = simulate(small(), SimOptions(control=False, frames=0))
    prop = simulate(small(law="proportional", params="{ k = 20.0 }"), SimOptions(frames=0))
    assert prop.law == "proportional" and prop.sprayed.sum() > 0
    assert prop.amount[-1] < 0.95 * off.amount[-1]
    m = loads_mission(SMALL.format(**{**_small_values(), "noise": 0.0}).replace(
        "[vehicles]", "collocated = true\n[vehicles]"))
    assert m.sensors.collocated
    col = simulate(m, SimOptions(frames=0))
    assert col.sprayed.sum() > 0 and np.all(col.sprayed <= m.vehicles.payload + 1e-12)
