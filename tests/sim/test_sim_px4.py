"""The --autopilot px4 flavour: MAVSDK's PX4 path (arm, takeoff, offboard) and OFFBOARD rules."""

from __future__ import annotations

import math
import struct

import pytest

from cropduster_sim.emulator import EmulatorConfig, EmulatorThread
from cropduster_sim.px4 import HOLD, OFFBOARD, PX4_AUTO, RETURN
from cropduster_sim.testing import Gcs, M, Repeater, wait_for

SPEEDUP = 4.0  # MAVSDK streams offboard setpoints at 20 Hz wall = 5 Hz simulated here


def px4_mode(hb) -> tuple[int, int]:
    return (hb.custom_mode >> 16) & 0xFF, (hb.custom_mode >> 24) & 0xFF


@pytest.fixture
def emu():
    th = EmulatorThread(
        EmulatorConfig(vehicles=1, base_port=0, speedup=SPEEDUP, autopilot="px4", boot_s=5.0)
    )  # 41 s is ArduCopter's
    th.start()
    yield th
    th.stop()


def test_mavsdk_px4_arm_takeoff_offboard(emu):
    from mavsdk import ComponentType, Configuration, Mavsdk
    from mavsdk.plugins.action import action
    from mavsdk.plugins.offboard import offboard
    from mavsdk.plugins.telemetry import telemetry

    sdk = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
    try:
        sdk.add_any_connection(f"tcpout://127.0.0.1:{emu.addresses[0][1]}")
        system = sdk.first_autopilot(5.0)
        assert system is not None and system.autopilot_type().name == "PX4"
        tel, act = telemetry.Telemetry(system), action.Action(system)
        off = offboard.Offboard(system)
        # PX4 streams telemetry unasked: position arrives without any set_rate call
        wait_for(lambda: math.isfinite(tel.position().latitude_deg), 10, "position")
        wait_for(lambda: tel.health().is_global_position_ok and tel.health().is_armable, 10, "health")
        act.set_takeoff_altitude(6.0)  # PARAM_SET MIS_TAKEOFF_ALT (parameter protocol)
        act.arm()
        act.takeoff()
        wait_for(lambda: tel.position().relative_altitude_m > 5.7, 15, "takeoff to 6 m")
        v = emu.vehicles[0]
        wait_for(lambda: v.px4_mode == (PX4_AUTO, HOLD), 5, "HOLD after takeoff")
        off.set_position_ned(offboard.PositionNedYaw(12.0, -4.0, -8.0, 0.0))
        off.start()
        wait_for(
            lambda: math.dist((v.n, v.e, v.d), (12.0, -4.0, -8.0)) < 0.3, 15, "offboard setpoint reached"
        )
        assert v.px4_mode == (OFFBOARD, 0)
        off.stop()
    finally:
        sdk.destroy()


def test_offboard_needs_a_setpoint_stream_and_falls_back_when_it_stops(emu):
    g = Gcs(emu.addresses[0][1])
    try:
        hb = g.wait_heartbeat()
        assert hb.autopilot == M.MAV_AUTOPILOT_PX4
        v = emu.vehicles[0]
        wait_for(lambda: v.ekf_ready, 10, "position estimate")
        assert g.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == 0
        assert g.command(M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, v.home.alt_m + 5.0) == 0
        wait_for(lambda: v.px4_mode == (PX4_AUTO, HOLD), 10, "takeoff complete")
        assert abs(v.alt - 5.0) < 0.35  # param7 is AMSL on PX4
        # no setpoints yet: OFFBOARD refused
        assert g.command(M.MAV_CMD_DO_SET_MODE, 1, OFFBOARD, 0) == M.MAV_RESULT_TEMPORARILY_REJECTED

        # stream position setpoints at 10 Hz simulated (from a background thread, so this
        # thread's pauses do not break the stream), then switch: accepted and obeyed
        def setpoint(mav) -> None:
            mav.set_position_target_local_ned_send(
                0, 1, 0, M.MAV_FRAME_LOCAL_NED, 3576, 6.0, 6.0, -5.0, 0, 0, 0, 0, 0, 0, 0, 0
            )

        stream = Repeater(emu.addresses[0][1], setpoint, period=0.1 / SPEEDUP).start()
        try:
            wait_for(lambda: len(v.setpoint_times) >= 3, 10, "setpoints streaming")
            assert g.command(M.MAV_CMD_DO_SET_MODE, 1, OFFBOARD, 0) == M.MAV_RESULT_ACCEPTED
            wait_for(lambda: math.hypot(v.n - 6.0, v.e - 6.0) <= 0.3, 10, "setpoint reached")
        finally:
            stream.close()
        hb = g.wait("HEARTBEAT", lambda m: px4_mode(m) == (OFFBOARD, 0))
        assert hb is not None
        # the stream stops: after COM_OF_LOSS_T (1 s) PX4 says so and returns (RTL without RC)
        hb = g.wait("HEARTBEAT", lambda m: px4_mode(m) == (PX4_AUTO, RETURN), timeout=5)
        assert hb is not None
        assert g.wait_text("Failsafe activated") is not None
        lost = [t for t, e in v.events if "offboard lost" in e][0]
        assert 1.0 <= lost - v.last_setpoint_t <= 1.2  # COM_OF_LOSS_T after the last setpoint
    finally:
        g.close()


def test_px4_parameters_are_px4_names_with_bytewise_ints(emu):
    g = Gcs(emu.addresses[0][1])
    try:
        g.wait_heartbeat()
        g.mav.param_request_read_send(1, 0, b"MAV_SYS_ID", -1)
        m = g.recv("PARAM_VALUE", cond=lambda m: m.param_id == "MAV_SYS_ID")
        assert m.param_type == M.MAV_PARAM_TYPE_INT32
        assert struct.unpack("<i", struct.pack("<f", m.param_value))[0] == 1
        g.mav.param_set_send(1, 0, b"MPC_XY_CRUISE", 3.0, M.MAV_PARAM_TYPE_REAL32)
        m = g.recv("PARAM_VALUE", cond=lambda m: m.param_id == "MPC_XY_CRUISE")
        assert m.param_value == 3.0
        assert emu.vehicles[0].params["WPNAV_SPEED"] == 300  # the flight model follows
    finally:
        g.close()


def test_servo_output_raw_streams_unasked_at_px4_sitls_rate(emu):
    """PX4 SITL streams SERVO_OUTPUT_RAW without a request at 9.9 Hz of its clock (measured on
    the offboard link over 590 s): the planner's and the world's pump readback; within 20 %."""
    g = Gcs(emu.addresses[0][1])
    try:
        first = g.recv("SERVO_OUTPUT_RAW", timeout=5)
        assert first is not None and first.port == 0
        n, last = 1, first
        end_us = first.time_usec + 5e6  # 5 simulated seconds
        while (m := g.recv("SERVO_OUTPUT_RAW", timeout=5)) is not None and m.time_usec < end_us:
            n, last = n + 1, m
        rate = (n - 1) / ((last.time_usec - first.time_usec) / 1e6)
        assert rate == pytest.approx(9.9, rel=0.2)
    finally:
        g.close()
