"""PX4's wind: WIND_COV (231) as PX4 SITL streams it (only with EKF2 drag fusion, in flight;
measured on PX4 SITL, docs/autopilot-notes.md "PX4 wind estimate (WIND_COV)"), sent so by the
emulator's PX4 flavour, and read by the PX4 link into the vehicle's wind in the local frame."""

from __future__ import annotations

import asyncio

import pytest

from cropduster.link.codec import mavlink as M
from cropduster.link.codec import new_mavlink
from cropduster.link.connect import open_vehicle
from cropduster.link.px4_wind import WindCovReader, wind_cov
from cropduster.link.vehicle import LinkConfig, VehicleState
from cropduster_sim.emulator import DEFAULT_HOME
from cropduster_sim.px4 import Px4Vehicle
from cropduster_sim.testing import Direct
from tests.link_helpers import start_emulator

SPEEDUP = 4.0


def _frame(north: float, east: float, var: float, v2: bool = True) -> bytes:
    """A WIND_COV frame packed by the MAVLink codec (version 2, or 1)."""
    mav = new_mavlink(1, 1)
    if not v2:
        mav.WIRE_PROTOCOL_VERSION = "1.0"
    msg = M.MAVLink_wind_cov_message(123456, north, east, 0.0, var, 0.0, float("nan"), 0.0, 0.0)
    return bytes(msg.pack(mav, force_mavlink1=not v2))


def test_wind_cov_frames_read_back_and_unsettled_estimates_are_kept_out():
    # PX4 SITL's last estimate of a 60 s flight with drag fusion (calm SIH air: its error)
    got = wind_cov(_frame(0.17825, -0.82486, 0.12877))
    assert got == pytest.approx((0.17825, -0.82486, 0.12877), rel=1e-6)
    assert wind_cov(_frame(3.0, 4.0, 0.0)) == pytest.approx((3.0, 4.0, 0.0))  # trailing zeros trimmed
    assert wind_cov(_frame(-1.5, 2.5, 0.5, v2=False)) == pytest.approx((-1.5, 2.5, 0.5))
    hb = M.MAVLink_heartbeat_message(2, 12, 0, 0, 0, 3).pack(new_mavlink(1, 1))
    assert wind_cov(bytes(hb)) is None
    s = VehicleState()
    read = WindCovReader(s)
    read(_frame(0.0, 0.0, 2.0))  # PX4's first: its wind states just started
    assert s.wind_m_s is None and read.unsettled == 1
    read(_frame(-6.0, 1.0, 0.13))  # air moving south at 6 m/s, east at 1
    assert s.wind_m_s == pytest.approx((1.0, -6.0))  # local x east, y north


def test_the_emulated_px4_sends_wind_cov_only_with_drag_fusion_in_flight():
    d = Direct(cls=Px4Vehicle)
    v = d.v
    v.params.set("SIM_WIND_SPD", 6.0)
    v.params.set("SIM_WIND_DIR", 270.0)
    assert v.build(M.MAVLINK_MSG_ID_WIND_COV) is None  # on the ground, no drag fusion
    v.flavour.px4.set("EKF2_DRAG_CTRL", 1)
    assert v.build(M.MAVLINK_MSG_ID_WIND_COV) is None  # still on the ground
    d.run(v.cfg.boot_s + 0.1)
    assert d.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_ACCEPTED
    takeoff_amsl = DEFAULT_HOME.alt_m + 5.0  # PX4's NAV_TAKEOFF altitude is AMSL
    assert d.command(M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, takeoff_amsl) == M.MAV_RESULT_ACCEPTED
    d.run(20.0)
    assert v.armed and not v.landed
    msg = v.build(M.MAVLINK_MSG_ID_WIND_COV)
    assert (msg.wind_x, msg.wind_y, msg.var_horiz) == pytest.approx((0.0, 6.0, 0.13), abs=1e-6)
    v.flavour.px4.set("EKF2_DRAG_CTRL", 0)
    assert v.build(M.MAVLINK_MSG_ID_WIND_COV) is None
    assert Direct().v.build(M.MAVLINK_MSG_ID_WIND_COV) is None  # ArduPilot sends WIND, not this


def test_the_px4_link_reads_the_emulators_wind_cov_in_flight(tmp_path):
    th = start_emulator(tmp_path, autopilot="px4", speedup=SPEEDUP)
    v = th.vehicles[0]
    v.params.set("SIM_WIND_SPD", 5.0)
    v.params.set("SIM_WIND_DIR", 0.0)  # from the north: the air moves south
    v.flavour.px4.set("EKF2_DRAG_CTRL", 1)

    async def fly() -> tuple:
        link = await open_vehicle(
            LinkConfig(f"tcp:127.0.0.1:{th.addresses[0][1]}", origin=DEFAULT_HOME, speedup=SPEEDUP)
        )
        try:
            await link.prepare()
            on_ground = link.state.wind_m_s
            await link.arm_and_takeoff(4.0)
            await link.wait_state(lambda: link.state.wind_m_s is not None, 20, "WIND_COV")
            return on_ground, link.state.wind_m_s
        finally:
            await link.close()

    try:
        on_ground, flying = asyncio.run(fly())
    finally:
        th.stop()
    assert on_ground is None  # nothing sent before take-off
    assert flying == pytest.approx((0.0, -5.0), abs=1e-4)
