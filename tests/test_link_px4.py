"""The PX4 link (MAVSDK, OFFBOARD) against the emulator's ``--autopilot px4`` over TCP.

Truth is the emulator's vehicle: its PX4 mode, position and pump output. Speedup 4, as MAVSDK
re-sends offboard setpoints at 20 Hz wall (5 Hz simulated here).
"""

from __future__ import annotations

import asyncio
import math

import pytest

from cropduster.errors import LinkError
from cropduster.link.px4 import Px4Link, mavsdk_url
from cropduster.link.vehicle import LinkConfig, Setpoint, open_vehicle
from sim.emulator import DEFAULT_HOME
from sim.px4 import OFFBOARD, PX4_AUTO, RETURN
from tests.link_helpers import start_emulator

SPEEDUP = 4.0


def test_px4_link_arms_takes_off_flies_offboard_sprays_and_returns(tmp_path):
    th = start_emulator(tmp_path, autopilot="px4", speedup=SPEEDUP)
    v = th.vehicles[0]
    goal = Setpoint(10.0, 15.0, 6.0)  # 10 m east, 15 m north, 6 m up

    async def fly() -> None:
        link = await open_vehicle(LinkConfig(f"tcp:127.0.0.1:{th.addresses[0][1]}",
                                             origin=DEFAULT_HOME, speedup=SPEEDUP))
        try:
            assert isinstance(link, Px4Link)  # chosen from HEARTBEAT.autopilot = 12
            await link.prepare()
            await link.arm_and_takeoff(6.0)
            assert v.armed and v.alt > 0.8 * 6.0 - 0.3
            link.set_target(goal)
            await link.wait_state(lambda: link.offboard_active, 20, "OFFBOARD")
            await link.wait_state(lambda: math.dist(link.state.position, goal.position) < 0.5, 60,
                                  "arrival")
            assert v.px4_mode == (OFFBOARD, 0)
            assert math.hypot(v.e - goal.x_m, v.n - goal.y_m) < 0.6  # the emulator's own position
            assert abs(v.alt - goal.alt_m) < 0.5
            await link.hold()
            await link.set_spray(0.5)
            lo, hi = v._ranges[9]
            assert v.servo[9] == round((lo + hi) / 2)
            await link.finish("rtl")
            assert v.servo[9] == lo  # pump off before the return
            await link.wait_state(lambda: link.state.mode == "RETURN_TO_LAUNCH", 10, "RTL mode")
            assert v.px4_mode == (PX4_AUTO, RETURN)
        finally:
            await link.close()

    try:
        asyncio.run(fly())
    finally:
        th.stop()


def test_px4_connection_urls_and_signing_refusal():
    assert mavsdk_url("tcp:127.0.0.1:5760") == "tcpout://127.0.0.1:5760"
    assert mavsdk_url("udpin:0.0.0.0:14540") == "udpin://0.0.0.0:14540"
    assert mavsdk_url("udpout:10.0.0.2:14550") == "udpout://10.0.0.2:14550"
    assert mavsdk_url("/dev/ttyUSB0,921600") == "serial:///dev/ttyUSB0:921600"
    with pytest.raises(LinkError, match="signing"):
        Px4Link(LinkConfig("tcp:127.0.0.1:1", signing_key=bytes(32)))
