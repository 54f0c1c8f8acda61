"""The planner in the wind: it aims each release upwind by the predicted drift (a lone drone's CVT
goal is the field's centroid less h u / v_s), holds the pumps off above the wind limit with
hysteresis, refuses a spray whose drift reaches a no-spray zone, and with its compensation lands
no deposit off target in a run where the uncompensated planner does."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from shapely.geometry import Point

from cropduster.config import load_mission
from cropduster.control import Controller
from cropduster.controller_io import Commands, Observations
from cropduster.simulation.closed_loop import SimOptions, StepEvent, evolve
from cropduster.simulation.world import TruthWorld
from cropduster.weather import SETTLING_M_S, wind_vector
from cropduster.weather.aim import WindAim
from cropduster.weather.truth import ON_TARGET, DriftLedger

ROOT = Path(__file__).resolve().parents[2]
DEMO = ROOT / "missions" / "demo-field.toml"
LONE = (
    "vehicles.count=1",
    "vehicles.initial_m=[[100.0, 60.0]]",
    "control.coverage='centralized'",
    "control.estimator='readings'",
    "control.start_s=0.0",
    "model.initial=5.0",
)


def _obs(m, t_s: float, readings=(), wind=None) -> Observations:
    n = m.vehicles.count
    pos = np.asarray(m.vehicles.initial_m, dtype=float)
    return Observations(pos, np.zeros((n, 2)), np.full(n, 8.0), np.full(n, t_s), readings, None, wind)


def _first_goal(*sets: str, wind=None) -> np.ndarray:
    m = load_mission(DEMO, [*LONE, *sets])
    ctrl = Controller(m)
    cmd = ctrl.step(0.0, _obs(m, 0.0, TruthWorld(m).sample(), wind))
    assert cmd.goal_update is not None
    return cmd.goal_update.goals_m[0]


def test_a_lone_drone_aims_upwind_of_the_centroid_by_the_drift():
    calm = _first_goal()
    centroid = np.array(load_mission(DEMO).field.polygon.centroid.coords[0])
    assert np.hypot(*(calm - centroid)) < 5.0  # uniform pest: the CVT goal is the centroid
    offset = 4.0 * 2.0 / SETTLING_M_S["medium"]  # 8.4 m
    north = _first_goal("weather.wind_m_s=2.0", "weather.wind_from_deg=180")  # blows north
    np.testing.assert_allclose(north, calm - [0.0, offset], atol=0.05)
    # a measured wind (the team's WIND) outranks the mission's forecast
    measured = _first_goal("weather.wind_m_s=2.0", "weather.wind_from_deg=180", wind=wind_vector(2.0, 90.0))
    np.testing.assert_allclose(measured, calm + [offset, 0.0], atol=0.05)
    off = _first_goal("weather.wind_m_s=2.0", "weather.wind_from_deg=180", "weather.compensate=false")
    np.testing.assert_allclose(off, calm, atol=1e-9)


def _gate(*sets: str):
    m = load_mission(DEMO, ["vehicles.max_wind_m_s=5.0", "product.max_wind_m_s=6.0", *sets])
    ctrl = Controller(m)
    return m, ctrl.wind_gate, WindAim(m.weather), ctrl.safety.fence


def _cmd(m, rates) -> Commands:
    n = m.vehicles.count
    z = np.zeros((n, 2))
    return Commands(0.0, z, z, z, np.asarray(rates, dtype=float))


def test_the_wind_limit_holds_the_pumps_off_with_hysteresis():
    m, gate, aim, _ = _gate()
    obs = _obs(m, 0.0)
    seen = []
    for speed in (4.0, 5.2, 4.8, 4.6, 4.4, 5.01):
        aim.update(0.0, wind_vector(speed, 180.0))  # into the field from the drones
        out = gate.apply(_cmd(m, [1.0, 0.0, 2.0, 1.0]), obs, aim)
        seen.append(bool(np.all(out.rates == 0)))
        if seen[-1]:
            assert [iv.vehicle for iv in out.interventions] == [0, 2, 3]
            assert {iv.rule for iv in out.interventions} == {"wind_limit"}
        assert out.wind is not None and out.wind["wind_m_s"] == pytest.approx(speed)
    # closes above 5, stays closed down to 4.5 (the 0.5 m/s hysteresis), opens at 4.4
    assert seen == [False, True, True, True, False, True]


def test_a_spray_whose_drift_reaches_the_farmstead_is_cut():
    m, gate, aim, fence = _gate("vehicles.count=1", "vehicles.initial_m=[[39.0, 85.0]]")
    zone = m.field.no_spray[0]  # the farmstead, 20-58 m east, from 108 m north
    obs = _obs(m, 0.0)
    gap = zone.distance(Point(39.0, 85.0))
    assert gap > 10.0 + fence.margin_m  # calm: its footprint is clear of the zone
    aim.update(0.0, np.zeros(2))
    assert gate.apply(_cmd(m, [1.0]), obs, aim).rates[0] == 1.0
    aim.update(0.0, wind_vector(3.0, 180.0))  # 12.6 m north, toward the farmstead
    out = gate.apply(_cmd(m, [1.0]), obs, aim)
    assert out.rates[0] == 0.0 and out.interventions[0].rule == "drift_no_spray"
    aim.update(0.0, wind_vector(3.0, 0.0))  # blowing south, away from it
    assert gate.apply(_cmd(m, [1.0]), obs, aim).rates[0] == 1.0


def _off_target(*sets: str) -> tuple[float, float]:
    """(off-target share, sprayed) of a short demo run, booked by the truth's drift ledger."""
    m = load_mission(DEMO, ["run.t_end_s=150", *sets])
    f = m.field
    ledger = DriftLedger(
        m.weather,
        f.polygon,
        f.no_spray,
        footprint_radius_m=m.vehicles.footprint_radius_m,
        scale_m=f.scale_m,
        bbox_min_m=f.bbox_min_m,
        dt_model=m.model.dt,
    )
    dt_s = m.model.dt * f.time_scale_s
    for ev in evolve(m, SimOptions(frames=0, snapshot_times=())):
        if isinstance(ev, StepEvent):
            ledger.sprays(ev.t - dt_s, ev.spray_positions_m, ev.rates)
    return 1.0 - ledger.deposit[ON_TARGET] / ledger.sprayed, ledger.sprayed


def test_with_compensation_no_deposit_lands_off_target():
    wind = ("weather.wind_m_s=3.0", "weather.wind_from_deg=0", "weather.turbulence=0.2")  # blows south
    raw, sprayed_raw = _off_target(*wind, "weather.compensate=false")
    comp, sprayed = _off_target(*wind)
    assert raw > 0.05 and sprayed_raw > 0  # over the south edge, where the team starts
    assert sprayed > 0.5 * sprayed_raw  # it still sprays
    assert comp == pytest.approx(0.0, abs=1e-9)
