"""WIND (168) end to end: the emulator reports SITL's SIM_WIND_SPD / SIM_WIND_DIR (set from the
mission's weather, or by PARAM_SET) as ArduCopter does, the ArduPilot link reads it into the
vehicle's state in the local frame, and the team's wind is the median of its vehicles'."""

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
from cropduster_sim.wind import set_mission_wind
from tests.link_helpers import SPEEDUP, start_emulator

DEMO = Path(__file__).resolve().parents[2] / "missions" / "demo-field.toml"


def test_the_team_wind_is_the_median_of_its_vehicles():
    assert team_wind([None, None]) is None
    got = team_wind([(3.0, 0.0), None, (3.2, 0.4), (40.0, -30.0)])  # one wild estimate
    np.testing.assert_allclose(got, [3.2, 0.0])


def test_the_emulator_sends_the_missions_wind_and_the_link_reads_it(tmp_path):
    th = start_emulator(tmp_path)
    try:
        v = th.vehicles[0]
        mission = load_mission(DEMO, ["weather.wind_m_s=6.0", "weather.wind_from_deg=270"])
        set_mission_wind([v.params], mission.weather)
        assert (v.params["SIM_WIND_SPD"], v.params["SIM_WIND_DIR"]) == (6.0, 270.0)

        async def run() -> list[tuple[float, float]]:
            cfg = LinkConfig(f"tcp:127.0.0.1:{th.addresses[0][1]}", origin=DEFAULT_HOME, speedup=SPEEDUP)
            link = await open_vehicle(cfg)
            assert isinstance(link, ArduPilotLink)
            try:
                await link.prepare()  # requests WIND at 1 Hz with the other streams
                await link.wait_state(lambda: link.state.wind_m_s is not None, 10, "WIND")
                first = link.state.wind_m_s
                await link.set_param("SIM_WIND_DIR", 0.0)  # now from the north: blows south
                await link.wait_state(lambda: link.state.wind_m_s[1] < -5.0, 10, "WIND after PARAM_SET")
                return [first, link.state.wind_m_s]
            finally:
                await link.close()

        west, north = asyncio.run(run())
        assert west == pytest.approx((6.0, 0.0), abs=1e-4)  # from the west: toward +x (east)
        assert north == pytest.approx((0.0, -6.0), abs=1e-4)
    finally:
        th.stop()
