"""The emulator's wind over time: a CSV series drives SITL's SIM_WIND_SPD / SIM_WIND_DIR at the
truth's time, the air follows a change over SIM_WIND_TC as a first-order lag (its closed form is
the truth here) and WIND reports it; SIM_WIND_TURB's turbulence has the statistics its
parameters give (RMS magnitude SIM_WIND_TURB, SITL's correlation time), only in the air."""

from __future__ import annotations

import math

import numpy as np
import pytest

from cropduster.config import load_mission
from cropduster_sim.emulator import DEFAULT_HOME
from cropduster_sim.testing import Direct, M
from cropduster_sim.vehicle import Vehicle, VehicleConfig
from cropduster_sim.wind import TURB_TC_S, Air, set_mission_wind
from cropduster_sim.world import World
from tests.service_helpers import write_mission

STEP_S = 20.0
TC_S = 5.0  # SITL's default SIM_WIND_TC


def _wind_ne(msg) -> tuple[float, float]:
    """WIND's direction-from and speed as the air's velocity (m/s north, east)."""
    a = math.radians(msg.direction)
    return -msg.speed * math.cos(a), -msg.speed * math.sin(a)


def test_the_emulators_wind_follows_a_csv_step_with_sitls_lag(tmp_path):
    csv = tmp_path / "wind.csv"
    csv.write_text(f"t_s,wind_m_s,wind_from_deg\n0,2,270\n{STEP_S},2,270\n{STEP_S + 0.05},6,0\n200,6,0\n")
    mp = write_mission(tmp_path, t_end=60.0)
    mp.write_text(mp.read_text() + f'\n[weather]\ncsv = "{csv}"\n')
    mission = load_mission(mp)
    vehicles = [
        Vehicle(VehicleConfig(k + 1, DEFAULT_HOME, boot_s=1.0)) for k in range(mission.vehicles.count)
    ]
    world = World(mission, vehicles)
    got: list[tuple[float, tuple[float, float], float]] = []
    t = 0.0
    while t < 60.0 - 1e-9:
        t = round(t + 0.05, 6)
        for v in vehicles:
            v.update(t)
        world.update(t)  # as the emulator's tick: the vehicles, then the world
        msg = vehicles[0].build(M.MAVLINK_MSG_ID_WIND)
        got.append((t, _wind_ne(msg), vehicles[0].params["SIM_WIND_SPD"]))
    world.close()
    before = [w for t, w, _ in got if t < STEP_S]
    assert all(w == pytest.approx((0.0, 2.0), abs=1e-9) for w in before)  # 2 m/s from the west
    for t, (n, e), spd in got:
        if t < STEP_S + 0.2:
            continue
        assert spd == pytest.approx(6.0)  # the parameter is the series' value at once
        decay = math.exp(-(t - STEP_S - 0.025) / TC_S)  # the lag's closed form, from the step
        assert n == pytest.approx(-6.0 * (1.0 - decay), abs=0.08), t
        assert e == pytest.approx(2.0 * decay, abs=0.03), t
    assert got[-1][1] == pytest.approx((-6.0, 0.0), abs=0.01)  # 6 m/s from the north at the end


def test_a_steady_missions_wind_sets_sitls_turbulence_from_its_intensity():
    d = Direct()
    from tests.weather.test_wind_link import DEMO

    m = load_mission(DEMO, ["weather.wind_m_s=6.0", "weather.wind_from_deg=90", "weather.turbulence=0.2"])
    set_mission_wind([d.v.params], m.weather)
    assert d.v.params["SIM_WIND_TURB"] == pytest.approx(1.2)  # intensity x mean speed: the std


@pytest.mark.parametrize("dt", [0.05, 0.01])
def test_turbulence_statistics_match_its_parameters(dt):
    d = Direct()
    p = d.v.params
    for name, value in (("SIM_WIND_SPD", 5.0), ("SIM_WIND_DIR", 270.0), ("SIM_WIND_TURB", 2.0)):
        p.set(name, value)
    air = Air(p, seed=7)
    n = 40000
    x = np.array([air.step(k * dt, dt) for k in range(1, n + 1)])
    np.testing.assert_allclose(x.mean(axis=0), [0.0, 5.0], atol=0.05)  # the mean wind: toward east
    g = x - np.array([0.0, 5.0])
    assert math.sqrt(float((g**2).sum(axis=1).mean())) == pytest.approx(2.0, rel=0.03)  # RMS |gust|
    np.testing.assert_allclose(g.std(axis=0), [2.0 / math.sqrt(2.0)] * 2, rtol=0.03)
    rho = [float(np.corrcoef(g[:-1, k], g[1:, k])[0, 1]) for k in range(2)]
    np.testing.assert_allclose(rho, [math.exp(-dt / TURB_TC_S)] * 2, atol=0.03)
    assert abs(float(np.corrcoef(g[:, 0], g[:, 1])[0, 1])) < 0.03  # north and east independent
    assert air.step((n + 1) * dt, dt, airborne=False) == pytest.approx((0.0, 5.0))  # none on the ground


def test_wind_carries_the_mean_while_the_airframe_flies_in_turbulence():
    d = Direct()
    for name, value in (("SIM_WIND_SPD", 5.0), ("SIM_WIND_DIR", 270.0), ("SIM_WIND_TURB", 2.0)):
        d.v.params.set(name, value)
    d.fly(10.0)
    for _ in range(10):
        d.run(0.5)
        msg = d.v.build(M.MAVLINK_MSG_ID_WIND)
        assert (msg.direction, msg.speed) == pytest.approx((270.0, 5.0), abs=1e-3)
