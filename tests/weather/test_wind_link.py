"""WIND (168) end to end: the emulator reports SITL's SIM_WIND_SPD / SIM_WIND_DIR (set from the
mission's weather, or by PARAM_SET) as ArduCopter does, and they push its airframe as SIM_WIND_N/E
do; the ArduPilot link reads WIND into the vehicle's state in the local frame, and the team's
wind is the median of its vehicles'."""

from __future__ import annotations

import asyncio
from pathlib import Path

import numpy as np
import pytest

from cropduster.config import load_mission
from cropduster.link.ardupilot import ArduPilotLink
from cropduster.link.connect import open_vehicle
from cropduster.link.vehicle import LinkConfig
from cropduster.weather.aim import team_wind
from cropduster_sim.emulator import DEFAULT_HOME
from cropduster_sim.testing import Direct, M
from cropduster_sim.wind import air_velocity_ne, set_mission_wind
from tests.link_helpers import SPEEDUP, start_emulator

DEMO = Path(__file__).resolve().parents[2] / "missions" / "demo-field.toml"


def test_the_team_wind_is_the_median_of_its_vehicles():
    assert team_wind([None, None]) is None
    got = team_wind([(3.0, 0.0), None, (3.2, 0.4), (40.0, -30.0)])  # one wild estimate
    assert got is not None
    np.testing.assert_allclose(got, np.array([3.2, 0.0]))


def test_the_emulator_sends_the_missions_wind_and_the_link_reads_it(tmp_path):
    th = start_emulator(tmp_path)
    try:
        v = th.vehicles[0]
        mission = load_mission(DEMO, ["weather.wind_m_s=6.0", "weather.wind_from_deg=270"])
        set_mission_wind([v.params], mission.weather)
        assert (v.params["SIM_WIND_SPD"], v.params["SIM_WIND_DIR"]) == (6.0, 270.0)

        async def run() -> list[tuple[float, float] | None]:
            cfg = LinkConfig(f"tcp:127.0.0.1:{th.addresses[0][1]}", origin=DEFAULT_HOME, speedup=SPEEDUP)
            link = await open_vehicle(cfg)
            assert isinstance(link, ArduPilotLink)
            try:
                await link.prepare()  # requests WIND at 1 Hz with the other streams

                def near(x: float, y: float) -> bool:
                    w = link.state.wind_m_s
                    return w is not None and abs(w[0] - x) < 1e-4 and abs(w[1] - y) < 1e-4

                # the air follows a change of SIM_WIND_* over SIM_WIND_TC (5 s), as SITL's does
                await link.wait_state(lambda: near(6.0, 0.0), 120, "WIND")
                first = link.state.wind_m_s
                await link.set_param("SIM_WIND_DIR", 0.0)  # now from the north: blows south
                await link.wait_state(lambda: (link.state.wind_m_s or (0, 0))[1] < -1.0, 10, "WIND turning")
                turning = link.state.wind_m_s
                await link.wait_state(lambda: near(0.0, -6.0), 120, "WIND again")
                return [first, turning, link.state.wind_m_s]
            finally:
                await link.close()

        west, turning, north = asyncio.run(run())
        assert west == pytest.approx((6.0, 0.0), abs=1e-4)  # from the west: toward +x (east)
        assert turning is not None and 0.5 < turning[0] < 5.5  # on its way, not a step
        assert north == pytest.approx((0.0, -6.0), abs=1e-4)
    finally:
        th.stop()


def test_sitls_wind_parameters_push_the_emulated_airframe():
    """SIM_WIND_SPD 10 from SIM_WIND_DIR 0 is air moving south at 10 m/s: flying north into it
    at full tilt (SIM_AIRSPEED_MAX 12) leaves 2 m/s over the ground, as SIM_WIND_N = -10 does."""
    d = Direct()
    d.v.params.set("SIM_WIND_SPD", 10.0)
    d.v.params.set("SIM_WIND_DIR", 0.0)
    d.v.params.set("SIM_AIRSPEED_MAX", 12.0)
    assert air_velocity_ne(d.v.params) == pytest.approx((-10.0, 0.0))
    d.fly(10.0)
    vel = 0b110111000111  # velocity only
    speeds = []
    for _ in range(20):
        d.run(0.25)
        d.local(0, 0, 0, mask=vel, vn=5.0)
        speeds.append(d.v.vn)
    assert max(speeds[-8:]) == pytest.approx(2.0, abs=0.02)
    msg = d.v.build(M.MAVLINK_MSG_ID_WIND)
    assert (msg.direction, msg.speed) == pytest.approx((0.0, 10.0))
