"""Guidance: dynamics vs closed-form solutions, limits, spray-law invariants, lawnmower cover."""

from __future__ import annotations

import math

import numpy as np
import pytest
from shapely.geometry import Polygon

from cropduster.errors import ConfigError
from cropduster.guidance.dynamics import Dynamics, VehicleState
from cropduster.guidance.lawnmower import Lawnmower
from cropduster.guidance.laws import (
    OriginalLaw,
    ProportionalLaw,
    SprayContext,
    limit_rates,
    make_spray_law,
)
from cropduster.guidance.routes import Route, WaypointPath, inside_path

U_FIELD = Polygon([(0, 0), (1, 0), (1, 1), (0.7, 1), (0.7, 0.3), (0.3, 0.3), (0.3, 1), (0, 1)])


def damped(x0: float, v0: float, kp: float, kv: float, t: np.ndarray) -> np.ndarray:
    """Closed-form x(t) of x'' + kv x' + kp x = 0 (under- or over-damped)."""
    disc = kv * kv / 4 - kp
    s = kv / 2
    if disc < 0:
        wd = math.sqrt(-disc)
        return np.exp(-s * t) * (x0 * np.cos(wd * t) + (v0 + s * x0) / wd * np.sin(wd * t))
    r = math.sqrt(disc)
    l1, l2 = -s + r, -s - r
    c2 = (v0 - l1 * x0) / (l2 - l1)
    c1 = x0 - c2
    return c1 * np.exp(l1 * t) + c2 * np.exp(l2 * t)


@pytest.mark.parametrize("kp,kv", [(6.0, 1.0), (1.0, 5.0), (9.0, 0.2)])
def test_second_order_matches_damped_oscillator(kp: float, kv: float) -> None:
    dyn = Dynamics(order=2, kp=kp, kv=kv)
    goal = np.array([[0.5, -0.25]])
    p0 = np.array([[0.1, 0.3]])
    v0 = np.array([[0.2, -0.4]])
    st = VehicleState(p0, v0)
    dt, n = 0.002, 2000
    xs = np.empty((n, 2))
    for i in range(n):
        st = dyn.step(st, goal, dt)
        xs[i] = st.position[0]
    t = dt * np.arange(1, n + 1)
    for axis in range(2):
        exact = goal[0, axis] + damped(p0[0, axis] - goal[0, axis], v0[0, axis], kp, kv, t)
        assert np.max(np.abs(xs[:, axis] - exact)) < 1e-10


def test_first_order_is_exact_exponential() -> None:
    dyn = Dynamics(order=1, kp=3.0)
    st = VehicleState.at_rest([[1.0, 2.0], [0.0, 0.0]])
    goal = np.array([[0.0, 0.0], [1.0, 1.0]])
    for _ in range(100):
        st = dyn.step(st, goal, 0.01)
    want = goal + (np.array([[1.0, 2.0], [0.0, 0.0]]) - goal) * math.exp(-3.0 * 1.0)
    np.testing.assert_allclose(st.position, want, atol=1e-12)


@pytest.mark.parametrize("order", [1, 2])
def test_limits_honoured_and_goal_still_reached(order: int) -> None:
    vmax, amax, dt = 0.3, 0.8, 0.01
    dyn = Dynamics(order=order, kp=6.0, kv=1.0, max_speed=vmax, max_accel=amax)
    st = VehicleState.at_rest([[0.0, 0.0], [1.0, 1.0], [0.5, 0.2]])
    goal = np.array([[2.0, 1.0], [-1.0, 0.5], [0.5, 0.2]])
    limited = False
    for _ in range(3000):
        new = dyn.step(st, goal, dt)
        speed = np.linalg.norm(new.velocity, axis=1)
        assert np.all(speed <= vmax * (1 + 1e-12))
        step_len = np.linalg.norm(new.position - st.position, axis=1)
        assert np.all(step_len <= vmax * dt * (1 + 1e-12))
        if order == 2:
            acc = np.linalg.norm(new.velocity - st.velocity, axis=1) / dt
            assert np.all(acc <= amax * (1 + 1e-9))
        limited |= bool(np.any(speed > vmax * 0.999))
        st = new
    assert limited, "the limits never engaged, so this test proved nothing"
    np.testing.assert_allclose(st.position, goal, atol=1e-3)


def test_bad_dynamics_rejected_naming_the_parameter() -> None:
    for kw, name in (({"order": 3}, "order"), ({"kp": -1.0}, "kp"), ({"max_speed": 0.0}, "max_speed")):
        with pytest.raises(ConfigError) as info:
            Dynamics(**kw)
        assert info.value.key == name and isinstance(info.value, ValueError)
        assert "vehicles." not in str(info.value)  # key paths are the caller's business


def test_waypoint_path_constant_speed() -> None:
    path = WaypointPath(np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 2.0]]), speed=0.5)
    assert path.length == pytest.approx(3.0)
    assert path.duration == pytest.approx(6.0)
    np.testing.assert_allclose(path.position(1.0), [0.5, 0.0])
    np.testing.assert_allclose(path.position(4.0), [1.0, 1.0])
    np.testing.assert_allclose(path.position(100.0), [1.0, 2.0])


def _ctx(rng: np.random.Generator, payload: np.ndarray, dt: float = 0.01) -> SprayContext:
    sensors = rng.uniform(0, 1, (200, 2))
    pos = rng.uniform(0, 1, (len(payload), 2))
    assign = np.argmin(np.linalg.norm(sensors[:, None] - pos[None], axis=2), axis=1)
    return SprayContext(
        t=1.0,
        dt=dt,
        positions=pos,
        sensor_positions=sensors,
        readings=rng.uniform(0, 3, 200),
        assignment=assign,
        payload_left=payload,
        max_rate=2.0,
        footprint_radius=0.1,
    )


def test_original_law_formula_and_caps(rng: np.random.Generator) -> None:
    payload = np.array([8.0, 4.0, 0.0, 1e-3])
    ctx = _ctx(rng, payload)
    law = make_spray_law("original", {"k": 0.5})
    raw = law(ctx)
    for i in range(4):
        cell = ctx.readings[ctx.assignment == i]
        want = 0.5 * payload[i] * (cell.mean() if len(cell) else 0.0)
        assert raw[i] == pytest.approx(want)
    r = limit_rates(raw, ctx)
    assert np.all(r >= 0) and np.all(r <= ctx.max_rate)
    assert r[2] == 0.0  # empty tank
    assert r[3] * ctx.dt <= payload[3] + 1e-15  # never more than what is left


def test_proportional_law_uses_footprint_mean(rng: np.random.Generator) -> None:
    ctx = _ctx(rng, np.full(3, 5.0))
    raw = ProportionalLaw(k=2.0)(ctx)
    for i in range(3):
        d = np.linalg.norm(ctx.sensor_positions - ctx.positions[i], axis=1)
        sel = ctx.readings[d <= 0.1]
        est = sel.mean() if len(sel) else ctx.readings[np.argmin(d)]
        assert raw[i] == pytest.approx(2.0 * est * math.pi * 0.01)


def test_tank_charged_by_release_never_overdrawn(rng: np.random.Generator) -> None:
    """Charging the tank rate x dt (what the pump released), a greedy law empties a small tank
    exactly and then stops: the total released equals the payload, never more."""
    payload0 = np.array([8.0, 0.5, 3.0])
    left = payload0.copy()
    released = np.zeros(3)
    law = OriginalLaw(k=50.0)
    for _ in range(500):
        ctx = _ctx(rng, left, dt=0.05)
        r = limit_rates(law(ctx), ctx)
        left = np.maximum(left - r * ctx.dt, 0.0)
        released += r * ctx.dt
        assert np.all(left >= 0.0)
    assert np.all(released <= payload0 * (1 + 1e-12))
    assert released[1] == pytest.approx(0.5, rel=1e-12)  # at max rate 2 it ran dry in 5 steps
    assert left[1] == 0.0


def test_custom_callable_and_registry_errors(rng: np.random.Generator) -> None:
    def mine(ctx: SprayContext) -> np.ndarray:
        return np.full(len(ctx.positions), 99.0)

    law = make_spray_law(mine)
    ctx = _ctx(rng, np.ones(2))
    assert np.all(limit_rates(law(ctx), ctx) == ctx.max_rate)
    for law_name, params, name in (
        ("nope", {}, "law"),
        ("original", {"gain": 1.0}, "gain"),
        ("original", {"k": -1.0}, "k"),
        ("original", {"k": "a"}, "k"),
        ("original", {"k": True}, "k"),
        ("lawnmower", {"total": -1.0}, "total"),
    ):
        with pytest.raises(ConfigError) as info:
            make_spray_law(law_name, params)
        assert info.value.key == name
    assert make_spray_law("lawnmower", {"total": 2}) == Lawnmower(total=2.0)


def test_inside_path_bends_at_the_notch_corners() -> None:
    a, b = np.array([0.15, 0.9]), np.array([0.85, 0.9])
    p = inside_path(U_FIELD, a, b)
    np.testing.assert_allclose(p, [a, [0.3, 0.3], [0.7, 0.3], b], atol=1e-12)
    want = 2 * math.hypot(0.15, 0.6) + 0.4  # independent: the taut string around the notch
    assert np.sum(np.linalg.norm(np.diff(p, axis=0), axis=1)) == pytest.approx(want)
    q = inside_path(U_FIELD, np.array([0.1, 0.1]), np.array([0.9, 0.2]))
    assert len(q) == 2  # visible: straight


def test_route_speeds_and_spray_flags() -> None:
    r = Route(np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0]]), np.array([0.5, 2.0]), np.array([True, False]))
    assert r.duration == pytest.approx(2.5) and r.spray_time == pytest.approx(2.0)
    np.testing.assert_allclose(r.position(1.0), [0.5, 0.0])
    np.testing.assert_allclose(r.position(2.25), [1.0, 0.5])
    np.testing.assert_allclose(r.position(9.0), [1.0, 1.0])
    assert r.spraying(1.9) and not r.spraying(2.1) and not r.spraying(3.0)
    with pytest.raises(ConfigError, match="speeds"):
        Route(np.array([[0.0, 0.0], [1.0, 0.0]]), np.array([0.0]), np.array([True]))


def test_open_loop_tracking_of_a_prescribed_path_has_the_analytic_lag() -> None:
    """Goal moving at constant velocity u: the 2nd-order vehicle settles kv*u/kp behind it
    (1st order: u/kp behind), the steady state of the paper's actuator dynamics."""
    path = WaypointPath(np.array([[0.0, 0.0], [100.0, 0.0]]), speed=0.5)
    for order, lag in ((2, 1.0 * 0.5 / 6.0), (1, 0.5 / 6.0)):
        dyn = Dynamics(order=order, kp=6.0, kv=1.0)
        st = VehicleState.at_rest([[0.0, 0.0]])
        dt = 0.01
        for k in range(2000):  # the goal is the path point at the end of each step
            st = dyn.step(st, path.position((k + 1) * dt)[None, :], dt)
        goal = path.position(2000 * dt)
        # the goal held over each step is on average u*dt/2 ahead of the moving point
        assert goal[0] - st.position[0, 0] == pytest.approx(lag - 0.5 * dt * 0.5, rel=1e-3)
        assert st.velocity[0, 0] == pytest.approx(0.5, rel=1e-4)
