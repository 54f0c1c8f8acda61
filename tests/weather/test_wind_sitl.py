"""The planner reads real ArduCopter SITL's wind estimate (opt-in): SITL blowing SIM_WIND_SPD 6
from SIM_WIND_DIR 270, the link's WIND is within 1 m/s and 20 degrees of it, and the planner with
max_wind_m_s = 5 holds every pump off on it.

Enabled when ARDUCOPTER_SITL names the SITL binary; run inside a private network namespace::

    unshare -n bash -c 'ip link set lo up; ARDUCOPTER_SITL=/work/shared/sitl/arducopter \\
        python -m pytest tests/weather/test_wind_sitl.py -q -s'
"""

from __future__ import annotations

import asyncio
import math
import os
import time
from pathlib import Path

import numpy as np
import pytest

from cropduster.config import load_mission
from cropduster.control import Controller
from cropduster.controller_io import Observations
from cropduster.geo import GeoOrigin
from cropduster.link.vehicle import LinkConfig
from cropduster.simulation.world import TruthWorld
from cropduster.weather.aim import team_wind
from tests.sitl_helpers import connect_retrying, start_sitl, stop_sitl

SITL = os.environ.get("ARDUCOPTER_SITL")
HOME = GeoOrigin(41.98702, -93.63125, 300.0)
SPEEDUP = float(os.environ.get("ARDUCOPTER_SITL_SPEEDUP", "5"))
DEMO = Path(__file__).resolve().parents[2] / "missions" / "demo-field.toml"


def _wind_in_flight(hover_s: float) -> list[tuple[float, float, float]]:
    """(vehicle s since takeoff, speed m/s, from deg) of the link's wind while SITL hovers."""

    async def run() -> list[tuple[float, float, float]]:
        link = await connect_retrying(LinkConfig("tcp:127.0.0.1:5760", origin=HOME, speedup=SPEEDUP))
        try:
            await link.prepare()
            await link.arm_and_takeoff(10.0)
            t0, out = time.monotonic(), []
            while (time.monotonic() - t0) * SPEEDUP < hover_s:
                await asyncio.sleep(1.0 / SPEEDUP)
                w = link.state.wind_m_s
                if w is not None:
                    u, v = w
                    frm = math.degrees(math.atan2(-u, -v)) % 360.0
                    out.append(((time.monotonic() - t0) * SPEEDUP, math.hypot(u, v), frm))
            await link.finish("land")
            return out
        finally:
            await link.close()

    return asyncio.run(run())


@pytest.mark.skipif(not SITL, reason="opt-in: set ARDUCOPTER_SITL to the SITL binary")
def test_the_planner_reads_sitls_wind_and_holds_the_pumps_off(tmp_path):
    assert SITL is not None
    parm = tmp_path / "wind.parm"
    # ArduCopter estimates the wind only with drag fusion: the coefficients ArduPilot's own wind
    # autotest (GPSForYawWindEstimation) uses for SITL's quad; SIM_WIND_T 1 makes the wind the
    # same at every height (SITL's default profile scales it down near the ground)
    parm.write_text(
        "SIM_WIND_SPD 6\nSIM_WIND_DIR 270\nSIM_WIND_TURB 0\nSIM_WIND_T 1\n"
        "EK3_DRAG_BCOEF_X 9.5\nEK3_DRAG_BCOEF_Y 9.5\nEK3_DRAG_MCOEF 0.082\n"
    )
    home = f"{HOME.lat_deg},{HOME.lon_deg},{HOME.alt_m:g},0"
    proc = start_sitl(SITL, tmp_path, speedup=SPEEDUP, home=home, defaults=[parm])
    try:
        rows = _wind_in_flight(60.0)
    finally:
        stop_sitl(proc)
    print("SITL wind (t_s, m/s, from deg):", [tuple(round(x, 2) for x in r) for r in rows[::5]])
    assert rows, "no WIND from SITL"
    t, speed, frm = rows[-1]
    assert abs(speed - 6.0) <= 1.0 and abs((frm - 270.0 + 180.0) % 360.0 - 180.0) <= 20.0, rows[-1]
    # the planner on that wind: above max_wind_m_s = 5, no drone may spray (and in 3 m/s it does)
    u = speed * -math.sin(math.radians(frm)), speed * -math.cos(math.radians(frm))
    sprayed, cut = _planner(u)
    assert sprayed == 0 and cut > 0
    assert _planner((0.0, 3.0))[0] > 0


def _planner(u: tuple[float, float]) -> tuple[int, int]:
    """(ticks with a pump on, wind_limit cuts) of 50 planner ticks on the demo with wind `u`."""
    m = load_mission(DEMO, ["vehicles.max_wind_m_s=5.0", "product.max_wind_m_s=5.0", "model.initial=5.0"])
    n = m.vehicles.count
    wind = team_wind([u] * n)
    ctrl, truth = Controller(m), TruthWorld(m)
    pos = np.asarray(m.vehicles.initial_m, dtype=float) + [[0.0, 40.0]]
    on = cuts = 0
    for k in range(50):
        t_s = m.control.start_s + 0.2 * k
        readings = truth.sample() if k % 10 == 0 else ()
        obs = Observations(pos, np.zeros((n, 2)), np.full(n, 8.0), np.full(n, t_s), readings, None, wind)
        cmd = ctrl.step(t_s, obs)
        on += bool(np.any(cmd.rates > 0))
        cuts += sum(iv.rule == "wind_limit" for iv in cmd.interventions)
    return on, cuts
