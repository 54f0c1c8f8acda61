"""Opt-in, on real PX4 SITL (SIH quadx): with EKF2 drag fusion on, PX4 streams WIND_COV on its
offboard link once airborne, none on the ground, and the PX4 link reads it into the vehicle's
wind (docs/autopilot-notes.md "PX4 wind estimate (WIND_COV)"). SIH's air is calm (this build has
no wind parameters), so the estimate is its error: 0.2-0.9 m/s measured.

Enabled when PX4_SITL names the PX4 SITL folder; run it inside a private network namespace:

    unshare -n bash -c 'ip link set lo up; PX4_SITL=/work/shared/px4sitl \\
        python -m pytest tests/weather/test_wind_px4_sitl.py -q -n 0'
"""

from __future__ import annotations

import asyncio
import math
import os
import subprocess
from pathlib import Path

import pytest

from cropduster.cli.px4sitl import OFFBOARD_PORT, Px4Team, runtime_folder
from cropduster.config import load_mission
from cropduster.link.connect import open_vehicle
from cropduster.link.px4 import Px4Link
from cropduster.link.vehicle import Autopilot, LinkConfig

PX4 = os.environ.get("PX4_SITL")
DEMO = Path(__file__).resolve().parents[2] / "missions" / "demo-field.toml"


@pytest.mark.skipif(not PX4, reason="opt-in: set PX4_SITL to the PX4 SITL folder (inside unshare -n)")
def test_px4_sitl_sends_wind_cov_in_flight_with_drag_fusion_and_the_link_reads_it(tmp_path, monkeypatch):
    assert PX4 is not None
    for name, value in (("EKF2_DRAG_CTRL", "1"), ("EKF2_BCOEF_X", "25"), ("EKF2_BCOEF_Y", "25")):
        monkeypatch.setenv(f"PX4_PARAM_{name}", value)
    mission = load_mission(DEMO)
    team = Px4Team(Path(PX4), mission, tmp_path)
    exe = runtime_folder(team.folder, tmp_path / "runtime")
    wd = tmp_path / "px4-0"
    with open(wd.parent / "px4.log", "wb") as log:
        proc = subprocess.Popen(
            team.command(exe, 0), cwd=wd, env=team.env(0), stdout=log, stderr=subprocess.STDOUT
        )

    async def fly() -> tuple:
        url = f"udpin:127.0.0.1:{OFFBOARD_PORT}"
        link = await open_vehicle(LinkConfig(url, origin=mission.field.origin, autopilot=Autopilot.PX4))
        try:
            assert isinstance(link, Px4Link)
            await link.prepare()
            await asyncio.sleep(3.0)
            on_ground = link.state.wind_m_s
            await link.arm_and_takeoff(4.0)
            await link.wait_state(lambda: link.state.wind_m_s is not None, 90, "a settled WIND_COV")
            return on_ground, link.state.wind_m_s
        finally:
            await link.close()

    try:
        on_ground, flying = asyncio.run(fly())
    finally:
        proc.terminate()
        try:
            proc.wait(10)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(10)
    assert on_ground is None  # PX4 publishes no wind estimate on the ground
    assert flying is not None and math.hypot(*flying) < 1.5  # calm air: the estimate's own error
