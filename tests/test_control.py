"""The Controller in the closed loop: link loss and refill cycles.

Truths used: the time a drone's telemetry stopped (the link rule: out within 2 s), the CVT of the
drones left (one generator: the weighted centroid of every reading), the tank arithmetic (a
refilled tank holds the payload again) and the event contract (pump off before RTL), checked by
`pump_off_violations` on the commands recorded from the loop.
"""

from __future__ import annotations

import numpy as np
import pytest

from cropduster.controller_io import Commands, EventKind
from cropduster.safety import pump_off_violations
from cropduster.simulation.closed_loop import GoalEvent, SampleEvent, SimOptions, StepEvent, evolve
from tests.simulation.test_simulate import small


def _run(m, **opts):
    samples, goals, steps = [], [], []
    for ev in evolve(m, SimOptions(frames=0, **opts)):
        {SampleEvent: samples, GoalEvent: goals, StepEvent: steps}.get(type(ev), []).append(ev)
    return samples, goals, steps


def _commands(steps, dt_s):
    """The recorded commands of each step (its tick is the step's start)."""
    return [
        Commands(round(ev.t - dt_s, 9), ev.goals_m, ev.positions_m, ev.velocities_m_s, ev.rates, ev.actions)
        for ev in steps
    ]


def _centroid(sensors_m, readings):
    w = np.maximum(readings, 0.0)
    return (w @ sensors_m) / w.sum()


def test_a_silent_drone_leaves_the_coverage_within_2_s_and_rejoins() -> None:
    m = small(scale=100.0, ts=10.0)  # seconds: dt 0.1, goals every 1 s from 2 s, t_end 15 s
    cut_from, cut_to = 5.0, 9.0
    samples, goals, steps = _run(m, link_cuts=((0, cut_from, cut_to),))
    dt_s = 0.1
    member = np.array([ev.in_coverage for ev in steps])
    tick = np.array([ev.t - dt_s for ev in steps])
    out = tick[~member[:, 0]]
    assert out.min() > cut_from + m.vehicles.link_timeout_s - 1e-9  # not before the timeout
    assert out.min() <= cut_from + 2.0  # ... and within 2 s of the last telemetry
    assert out.max() < cut_to and member[tick >= cut_to - 1e-9, 0].all()  # back when it talks
    assert member[:, 1].all()
    # no spray from the moment the link is declared lost until it is back
    lost = (tick >= out.min() - 1e-9) & (tick < cut_to - 1e-9)
    assert np.all(np.array([ev.rates[0] for ev in steps])[lost] == 0.0)
    # the other drone's goal is recomputed at once, to the CVT of one drone: the centroid of
    # the whole field's readings (the sample taken at that tick)
    replan = [g for g in goals if abs(g.t - out.min()) < 1e-9]
    assert replan, "no goal update when the drone left"
    reading = [s for s in samples if s.t <= replan[0].t + 1e-9][-1].readings
    want = _centroid(m.sensors.positions_m, reading)
    np.testing.assert_allclose(replan[0].goals_m[1], want, atol=1e-6 * 100)
    kinds = [(a.kind, a.vehicle) for ev in steps for a in ev.actions]
    assert (EventKind.PUMP_OFF, 0) in kinds and (EventKind.EXCLUDE, 0) in kinds
    assert (EventKind.INCLUDE, 0) in kinds
    assert pump_off_violations(_commands(steps, dt_s)) == []


def test_a_dry_drone_goes_home_refills_and_rejoins_while_the_other_covers() -> None:
    sets = (
        "vehicles.payload=0.3",
        "vehicles.spray_max_rate=4",
        "control.params.k=1",
        "vehicles.refill_s=0.5",
        "vehicles.altitude_m=0.2",
    )
    m = small(sets=sets, t_end=4.0)
    samples, goals, steps = _run(m)
    dt_s = float(m.model.dt)
    home = m.vehicles.initial_m
    payload0 = float(m.vehicles.payload)
    actions = [(round(ev.t - dt_s, 9), a.kind, a.vehicle) for ev in steps for a in ev.actions]
    released = np.sum([ev.rates * m.model.dt for ev in steps], axis=0)
    for i in range(2):
        mine = [(t, k) for t, k, v in actions if v == i]
        kinds = [k for _, k in mine]
        # pump off, home, (out of the coverage), take off refilled, back in the coverage
        assert kinds[:4] == [EventKind.PUMP_OFF, EventKind.RTL, EventKind.EXCLUDE, EventKind.TAKEOFF], kinds
        assert EventKind.INCLUDE in kinds[4:]
        t_rtl = next(t for t, k in mine if k == EventKind.RTL)
        t_off = next(t for t, k in mine if k == EventKind.TAKEOFF)
        away = [ev for ev in steps if t_rtl - 1e-9 <= ev.t - dt_s < t_off]
        assert all(ev.rates[i] == 0.0 for ev in away)
        at_home = [ev for ev in away if np.allclose(ev.positions_m[i], home[i], atol=1e-9)]
        assert at_home, f"drone {i} never reached home"
        # refilled: the tank holds the payload again when it takes off
        took_off = next(ev for ev in steps if ev.t - dt_s >= t_off - 1e-9)
        assert took_off.payload_left[i] == pytest.approx(payload0)
        assert t_off - t_rtl >= float(m.vehicles.refill_s)
    assert np.all(released > payload0 * 1.2)  # a second fill was sprayed too
    # while one drone was away, the other's goal was the CVT of one generator
    solo = [
        g
        for g in goals
        if sum(1 for t, k, _ in actions if k == EventKind.EXCLUDE and t <= g.t + 1e-9)
        - sum(1 for t, k, _ in actions if k == EventKind.INCLUDE and t <= g.t + 1e-9)
        == 1
    ]
    assert solo
    g = solo[0]
    away_i = next(v for t, k, v in reversed(actions) if k == EventKind.EXCLUDE and t <= g.t + 1e-9)
    reading = [s for s in samples if s.t <= g.t + 1e-9][-1].readings
    np.testing.assert_allclose(g.goals_m[1 - away_i], _centroid(m.sensors.positions_m, reading), atol=1e-6)
    assert pump_off_violations(_commands(steps, dt_s)) == []


def test_setpoints_keep_the_margin_the_zone_and_the_separation_in_the_loop() -> None:
    zone = [[0.45, 0.0], [0.6, 0.0], [0.6, 0.5], [0.45, 0.5]]  # between the drones and the source
    sets = ("vehicles.min_separation_m=0.15", "vehicles.fence_margin_m=0.05")
    m = small(sets=sets, no_spray=f"no_spray_m = [{zone}]", init="[[0.3, 0.3], [0.35, 0.35]]")
    from shapely.geometry import Point, Polygon

    allowed = m.field.polygon.buffer(-0.05).difference(Polygon(zone)).buffer(1e-9)
    _, _, steps = _run(m)
    rules = set()
    for ev in steps:
        p = ev.positions_m
        assert all(allowed.covers(Point(q)) for q in p)
        assert np.hypot(*(p[0] - p[1])) >= 0.15 * (1 - 1e-9)
        rules |= {iv.rule for iv in ev.interventions}
    assert {"separation", "geofence"} <= rules  # both rules had to act: the test proved something


def test_readings_density_keeps_the_latest_reading_of_each_sensor() -> None:
    from cropduster.estimator.sources import ReadingsDensity
    from cropduster.sensors import Reading, ReadingBatch

    d = ReadingsDensity()
    d.update(0.0, ReadingBatch(0.0, (0, 1, 2), [[0, 0], [1, 0], [2, 0]], [1.0, 2.0, 3.0]))
    d.update(0.5, ())  # nothing new: nothing changes
    d.update(1.0, [Reading(1, 1.0, 1.0, 0.5, 5.0), Reading("drone-1", 1.0, 4.0, 4.0, 7.0)])
    pts, vals = d.density()
    np.testing.assert_array_equal(pts, [[0, 0], [1, 0.5], [2, 0], [4, 4]])
    np.testing.assert_array_equal(vals, [1.0, 5.0, 3.0, 7.0])
    # a whole batch of the same sensors replaces every value (the fast path)
    d.update(2.0, ReadingBatch(2.0, (0, 1, 2, "drone-1"), pts, [0.0, 0.1, 0.2, 0.3]))
    np.testing.assert_array_equal(d.density()[1], [0.0, 0.1, 0.2, 0.3])


def test_the_model_estimator_drives_the_cvt_and_is_reported_beside_the_truth() -> None:
    """control.estimator = "model": the goals are the CVT of the estimate at the grid nodes in
    the field (recomputed here from the estimate the loop reported at that tick), the estimate
    never sees the mission's source, and summary.json carries its amount beside the truth's."""
    from cropduster import coverage
    from cropduster.scenario import build_grid
    from cropduster.simulation.closed_loop import EstimateEvent, simulate

    m = small(sets=("control.estimator='model'", "run.t_end_s=0.6"))
    grid = build_grid(m)
    nodes = m.field.to_metres(np.column_stack([grid.x.ravel(), grid.y.ravel()]))
    inside = m.field.contains_m(nodes)
    events = list(evolve(m, SimOptions(frames=0)))
    estimates = {round(ev.t, 9): ev for ev in events if isinstance(ev, EstimateEvent)}
    checked = 0
    for g in (ev for ev in events if isinstance(ev, GoalEvent)):
        est = estimates[round(g.t, 9)]  # the estimate this tick's goals were computed from
        want = coverage.lloyd(
            nodes[inside],
            est.mean.ravel()[inside],
            g.positions_m,
            region=m.field.polygon,
            tol=1e-6,
            max_iter=200,
            cells=False,
        ).generators
        np.testing.assert_allclose(g.goals_m, want, atol=1e-9)
        checked += 1
    assert checked >= 3
    r = simulate(m, SimOptions(frames=0))
    s = r.summary()
    assert s["estimator"] == "model" and len(s["amount_estimate"]) == len(s["amount"])
    assert s["amount_estimate"][0] == 0.0 < s["amount_estimate"][-1]
    # sparse readings of a spreading plume: the estimate is in the truth's range (measured 6 %)
    assert s["amount_estimate"][-1] == pytest.approx(s["amount"][-1], rel=0.3)
    assert len(r.estimates) == len(r.snapshots)


def test_a_drone_not_yet_heard_from_is_not_yet_joined_not_lost() -> None:
    """Before a drone's first telemetry nothing was pumping and no link was up: it is `not yet
    joined` (no PUMP_OFF); it `joins` when heard, and only a link that was up can be `lost`
    (PUMP_OFF first), after which it `rejoins`."""
    from cropduster.control import Controller
    from cropduster.controller_io import Observations

    m = small(scale=100.0, ts=10.0)  # dt 0.1 s, link_timeout_s 1 s
    ctrl = Controller(m)
    home = np.asarray(m.vehicles.initial_m, dtype=float).reshape(-1, 2)
    first, silent, back = 0.5, 3.0, 6.0  # drone 0's telemetry; drone 1 talks from t = 0
    events, cmds = [], []
    for k in range(80):
        t = round(0.1 * k, 9)
        t0 = -np.inf if t < first else min(t, silent) if t < back else t
        cmd = ctrl.step(t, Observations(home, np.zeros((2, 2)), np.full(2, 1.0), [t0, t]))
        cmds.append(cmd)
        events += [(t, e.vehicle, e.kind, e.reason) for e in cmd.events]
    assert [e for e in events if e[1] == 1] == []  # heard from t = 0: in from the start
    mine = [(t, kind, why) for t, _, kind, why in events]
    assert mine[:2] == [(0.0, EventKind.EXCLUDE, "not yet joined"), (0.5, EventKind.INCLUDE, "joins")]
    t_lost = mine[2][0]
    assert 4.0 < t_lost <= 4.1 + 1e-9  # silent from 3 s, out after the 1 s timeout
    assert mine[2:] == [
        (t_lost, EventKind.PUMP_OFF, "link lost"),
        (t_lost, EventKind.EXCLUDE, "link lost"),
        (back, EventKind.INCLUDE, "rejoins"),
    ]
    assert pump_off_violations(cmds) == []
