"""The emulator flown by plain pymavlink over real TCP sockets: the GUIDED sequence and refusals."""

from __future__ import annotations

import math
import statistics
import time

import pytest

from cropduster_sim.emulator import EmulatorConfig, EmulatorThread
from cropduster_sim.testing import Direct, Gcs, M, Repeater, ekf_ready, ready_gcs, take_off

SPEEDUP = 20.0


@pytest.fixture
def emulator():
    """Factory: start an emulator on ephemeral ports, connect a Gcs; everything closed after."""
    made: list = []

    def make(vehicles: int = 1, **kw) -> tuple[EmulatorThread, Gcs]:
        kw.setdefault("speedup", SPEEDUP)
        kw.setdefault("boot_s", 10.0)  # SITL's 41 s boot, shortened to keep the suite quick
        th = EmulatorThread(EmulatorConfig(vehicles=vehicles, base_port=0, **kw))
        th.start()
        made.append(th)
        g = Gcs(th.addresses[0][1])
        made.append(g)
        assert g.wait_heartbeat() is not None
        return th, g

    yield make
    for obj in reversed(made):
        obj.close() if isinstance(obj, Gcs) else obj.stop()


def test_only_heartbeats_until_streams_are_requested(emulator):
    th, g = emulator()
    end = time.monotonic() + 10.0 / SPEEDUP  # 10 simulated seconds, through the boot period
    types = set()
    while time.monotonic() < end:
        m = g.recv(None, timeout=0.05)
        if m is not None:
            types.add(m.get_type())
    assert "HEARTBEAT" in types
    # what SITL sends unasked: boot PARAM_VALUEs, TIMESYNC requests, origin and home
    assert types <= {
        "HEARTBEAT",
        "STATUSTEXT",
        "HOME_POSITION",
        "GPS_GLOBAL_ORIGIN",
        "PARAM_VALUE",
        "TIMESYNC",
    }, types
    # a requested stream arrives at the requested rate (measured on the vehicle's own clock)
    assert g.request(M.MAVLINK_MSG_ID_LOCAL_POSITION_NED, 4) == M.MAV_RESULT_ACCEPTED
    stamps = []
    while len(stamps) < 12:
        m = g.recv("LOCAL_POSITION_NED", timeout=2)
        assert m is not None
        stamps.append(m.time_boot_ms)
    gaps = [b - a for a, b in zip(stamps[1:], stamps[2:], strict=False)]
    assert 200 <= statistics.median(gaps) <= 350, gaps
    # and stops when the interval is -1
    assert g.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_LOCAL_POSITION_NED, -1) == 0
    g.recv(None, timeout=0.1)  # drain what was in flight
    assert g.recv("LOCAL_POSITION_NED", timeout=0.3) is None
    # REQUEST_DATA_STREAM (the older way MAVProxy uses) starts the POSITION group
    g.mav.request_data_stream_send(th.vehicles[0].sysid, 0, M.MAV_DATA_STREAM_POSITION, 4, 1)
    assert g.recv("GLOBAL_POSITION_INT", timeout=2) is not None
    # MAV_CMD_REQUEST_MESSAGE sends one message once
    assert g.command(M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_AUTOPILOT_VERSION) == 0
    av = g.recv("AUTOPILOT_VERSION", timeout=2)
    assert av is not None and av.capabilities & M.MAV_PROTOCOL_CAPABILITY_MAVLINK2


def test_full_guided_sequence(emulator):
    th, g = emulator()
    hb = g.recv("HEARTBEAT")
    assert (hb.type, hb.autopilot) == (M.MAV_TYPE_QUADROTOR, M.MAV_AUTOPILOT_ARDUPILOTMEGA)
    assert hb.get_srcSystem() == 1 and hb.get_srcComponent() == 1
    assert hb.base_mode & M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    assert not hb.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED
    take_off(g, 10.0)
    hb = g.wait("HEARTBEAT", lambda m: m.custom_mode == 4)
    assert hb.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED
    # a LOCAL_NED position setpoint (type_mask 3576 = position only) is reached
    g.goto_local(20.0, -15.0, -12.0)
    m = g.wait("LOCAL_POSITION_NED", lambda m: math.dist((m.x, m.y, m.z), (20.0, -15.0, -12.0)) < 0.3)
    assert m is not None
    # GLOBAL_POSITION_INT agrees with the local position through the vehicle's home
    v = th.vehicles[0]
    gp = g.recv("GLOBAL_POSITION_INT")
    e, n, _u = v.home.to_enu(gp.lat / 1e7, gp.lon / 1e7, v.home.alt_m)
    assert abs(n - 20.0) < 0.5 and abs(e + 15.0) < 0.5 and abs(gp.relative_alt / 1000 - 12) < 0.5
    # a GLOBAL_INT setpoint (frame 6, relative altitude) is reached too
    lat, lon, _ = v.home.to_geodetic(5.0, -10.0, 0.0)  # 5 m east, 10 m south of home
    g.mav.set_position_target_global_int_send(
        0,
        1,
        0,
        M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
        3576,
        int(lat * 1e7),
        int(lon * 1e7),
        8.0,
        0,
        0,
        0,
        0,
        0,
        0,
        0,
        0,
    )
    assert (
        g.wait("LOCAL_POSITION_NED", lambda m: math.dist((m.x, m.y, m.z), (-10.0, 5.0, -8.0)) < 0.3)
        is not None
    )
    # NaN in ignored fields is fine; NaN in a used field stops the vehicle (counted), as ArduCopter
    nan = float("nan")
    g.mav.set_position_target_local_ned_send(
        0, 1, 0, M.MAV_FRAME_LOCAL_NED, 3576, nan, 0, -8, 0, 0, 0, 0, 0, 0, 0, 0
    )
    g.mav.set_position_target_local_ned_send(
        0, 1, 0, M.MAV_FRAME_LOCAL_NED, 3576, -4.0, 6.0, -8.0, nan, nan, nan, nan, nan, nan, nan, nan
    )
    assert (
        g.wait("LOCAL_POSITION_NED", lambda m: math.dist((m.x, m.y, m.z), (-4.0, 6.0, -8.0)) < 0.3)
        is not None
    )
    assert v.stats.ignored["setpoint_nan"] == 1
    # velocity setpoint (positions ignored), streamed (it times out after GUID_TIMEOUT, 3 s):
    # moves north at ~2 m/s
    with Repeater(
        th.addresses[0][1],
        lambda mav: mav.set_position_target_local_ned_send(
            0, 1, 0, M.MAV_FRAME_LOCAL_NED, 0b110111000111, 0, 0, 0, 2.0, 0, 0, 0, 0, 0, 0, 0
        ),
        period=0.05,
    ):
        m = g.wait("LOCAL_POSITION_NED", lambda m: abs(m.vx - 2.0) < 0.05)
    assert m is not None and abs(m.vy) < 0.05
    # DO_SET_SERVO on output 11 shows in SERVO_OUTPUT_RAW's MAVLink 2 extension fields
    assert g.command(M.MAV_CMD_DO_SET_SERVO, 11, 1750) == M.MAV_RESULT_ACCEPTED
    assert g.wait("SERVO_OUTPUT_RAW", lambda m: m.servo11_raw == 1750) is not None
    # LAND descends and disarms on touchdown
    assert g.set_mode(9) == M.MAV_RESULT_ACCEPTED
    hb = g.wait(
        "HEARTBEAT", lambda m: not m.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED, timeout=60 / SPEEDUP + 5
    )
    assert hb is not None and hb.custom_mode == 9
    lp = g.recv("LOCAL_POSITION_NED")
    assert abs(lp.z) < 0.05


def test_refusals(emulator):
    th, g = emulator()
    ready_gcs(g)
    # takeoff while disarmed
    assert g.set_mode(4) == 0
    assert g.command(M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 10) == M.MAV_RESULT_FAILED
    # outputs 1-4 are the motors
    for ch in (1, 4):
        assert g.command(M.MAV_CMD_DO_SET_SERVO, ch, 1500) == M.MAV_RESULT_FAILED
        assert g.wait_text(f"Channel {ch} is already in use")
    # unknown mode
    assert g.set_mode(99) == M.MAV_RESULT_FAILED
    # setpoint outside GUIDED is ignored: fly, switch to LOITER, send a far setpoint
    assert g.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == 0
    assert g.command(M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 5) == 0
    assert g.wait("LOCAL_POSITION_NED", lambda m: m.z < -4.8) is not None
    # a second takeoff while flying fails
    assert g.command(M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 10) == M.MAV_RESULT_FAILED
    assert g.set_mode(5) == 0
    g.goto_local(40.0, 40.0, -5.0)
    t_end = th.vehicles[0].t + 8.0  # 8 simulated seconds: long enough to have moved 30 m
    m = g.wait("LOCAL_POSITION_NED", lambda m: m.time_boot_ms / 1000 > t_end)
    assert math.hypot(m.x, m.y) < 0.5
    assert th.vehicles[0].stats.ignored["setpoint_not_guided"] >= 1
    # disarm in the air is refused without force
    assert g.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 0) == M.MAV_RESULT_FAILED


def test_refusals_before_position_estimate(emulator):
    th, g = emulator(boot_s=30.0)
    ready_gcs_no_wait = (M.MAVLINK_MSG_ID_EKF_STATUS_REPORT, M.MAVLINK_MSG_ID_LOCAL_POSITION_NED)
    for mid in ready_gcs_no_wait:
        g.request(mid, 5)
    ek = g.wait("EKF_STATUS_REPORT", lambda m: not m.flags & 0x400)  # attitude up, no position
    assert ek is not None and not ekf_ready(ek)
    # position modes are refused; GUIDED is accepted (as SITL does) but arming there needs position
    assert g.set_mode(5) == M.MAV_RESULT_FAILED
    assert g.set_mode(4) == M.MAV_RESULT_ACCEPTED
    assert g.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_FAILED
    assert g.wait_text("Arm: ")  # "Arm: AHRS: waiting for home", then "Accels inconsistent"
    # wait for the estimate: GUIDED entered early still makes NAV_TAKEOFF fail (result 4) ...
    assert g.wait("EKF_STATUS_REPORT", ekf_ready, timeout=40 / SPEEDUP + 5) is not None
    assert g.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_ACCEPTED
    assert g.command(M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 10) == M.MAV_RESULT_FAILED
    # ... until the mode is changed away and back
    assert g.set_mode(5) == 0 and g.set_mode(4) == 0
    assert g.command(M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 10) == M.MAV_RESULT_ACCEPTED


def test_every_command_gets_an_ack(emulator):
    th, g = emulator()
    # ids no MAVLink dialect defines (ArduCopter accepts DO_SET_ROI, LOITER_UNLIM, ... so
    # those are no test of the UNSUPPORTED path)
    for cmd in (31337, 7, 65000):
        assert cmd not in M.enums["MAV_CMD"]
        assert g.command(cmd, 1, 2, 3) == M.MAV_RESULT_UNSUPPORTED
    assert g.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, 9999, 1e5) == M.MAV_RESULT_FAILED
    # COMMAND_INT gets its ACK too (unknown and known)
    for cmd, want in ((31337, M.MAV_RESULT_UNSUPPORTED), (M.MAV_CMD_DO_SET_MODE, M.MAV_RESULT_ACCEPTED)):
        g.mav.command_int_send(1, 0, 0, cmd, 0, 0, 1, 4, 0, 0, 0, 0, 0)
        ack = g.recv("COMMAND_ACK", cond=lambda m, cmd=cmd: m.command == cmd)
        assert ack is not None and ack.result == want
    # TIMESYNC and PING requests are answered (clients use them to estimate latency)
    g.mav.timesync_send(0, 123456789)
    ts = g.recv("TIMESYNC", cond=lambda m: m.ts1 == 123456789)
    assert ts is not None and ts.tc1 > 0
    g.mav.ping_send(42, 7, 0, 0)
    ping = g.recv("PING", cond=lambda m: m.seq == 7)
    assert ping is not None and ping.time_usec == 42 and ping.target_system == 255
    # commands for another system id are ignored (no ACK, nothing done) and counted
    assert g.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1, timeout=0.5, target_system=7) is None
    assert th.vehicles[0].stats.ignored["other_system"] >= 1
    assert not th.vehicles[0].armed


def test_parameters(emulator):
    th, g = emulator()
    g.mav.param_request_list_send(1, 0)
    got: dict[str, tuple[float, int, int]] = {}
    count = None
    while count is None or len(got) < count:
        m = g.recv("PARAM_VALUE", timeout=5)
        assert m is not None, f"only {len(got)} of {count} parameters arrived"
        count = m.param_count
        got[m.param_id] = (m.param_value, m.param_index, m.param_type)
    assert sorted(i for _, i, _ in got.values()) == list(range(count))
    for name in (
        "MAV_SYSID",
        "MAV_GCS_SYSID",
        "FS_GCS_ENABLE",
        "FS_GCS_TIMEOUT",
        "WPNAV_SPEED",
        "DISARM_DELAY",
        "BATT_CAPACITY",
        "SPRAY_ENABLE",
        "SPRAY_PUMP_RATE",
        "SPRAY_PUMP_MIN",
        "SPRAY_SPEED_MIN",
        "SPRAY_SPINNER",
        *(f"SERVO{c}_FUNCTION" for c in range(9, 17)),
    ):
        assert name in got, name
    assert got["MAV_SYSID"][0] == 1 and got["MAV_GCS_SYSID"][0] == 255
    assert got["SERVO9_FUNCTION"][0] == 0  # SITL's copter.parm: outputs 9-16 have no function
    assert count >= 1354  # SITL's list (a client's list handling must cope with it)
    # read by name and by index
    g.mav.param_request_read_send(1, 0, b"WPNAV_SPEED", -1)
    m = g.recv("PARAM_VALUE", cond=lambda m: m.param_id == "WPNAV_SPEED")
    assert m.param_value == 1000  # SITL's default
    idx = got["DISARM_DELAY"][1]
    g.mav.param_request_read_send(1, 0, b"", idx)
    assert g.recv("PARAM_VALUE", cond=lambda m: m.param_index == idx).param_id == "DISARM_DELAY"
    # PARAM_SET echoes PARAM_VALUE and the new value governs the flight (speed limit)
    g.mav.param_set_send(1, 0, b"WPNAV_SPEED", 200, M.MAV_PARAM_TYPE_REAL32)
    m = g.recv("PARAM_VALUE", cond=lambda m: m.param_id == "WPNAV_SPEED")
    assert m.param_value == 200
    take_off(g, 5.0)
    g.goto_local(60.0, 0.0, -5.0)
    speeds = []
    while True:
        m = g.recv("LOCAL_POSITION_NED")
        speeds.append(math.hypot(m.vx, m.vy))
        if m.x > 55:
            break
    assert 1.9 < max(speeds) <= 2.0 + 1e-3
    # an unknown name gets no reply (as ArduPilot) and nothing changes
    g.mav.param_set_send(1, 0, b"NO_SUCH_PARAM", 1, M.MAV_PARAM_TYPE_REAL32)
    assert g.recv("PARAM_VALUE", timeout=0.3, cond=lambda m: m.param_id == "NO_SUCH_PARAM") is None


def test_auto_disarm_after_arming_without_takeoff(emulator):
    th, g = emulator()
    ready_gcs(g)
    assert g.set_mode(4) == 0
    assert g.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == 0
    hb = g.wait(
        "HEARTBEAT", lambda m: not m.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED, timeout=20 / SPEEDUP + 5
    )
    assert hb is not None
    ev = dict((e, t) for t, e in th.vehicles[0].events)
    assert 10.0 <= ev["disarmed:auto"] - ev["armed"] < 10.5  # DISARM_DELAY on the sim clock


def test_two_vehicles_have_their_own_ids_and_ports(emulator):
    th, g0 = emulator(vehicles=2)
    g1 = Gcs(th.addresses[1][1])
    try:
        hb = g1.wait_heartbeat()
        assert hb.get_srcSystem() == 2
        assert th.addresses[0][1] != th.addresses[1][1]
        # two clients on one vehicle at once: both get heartbeats, a command from one acts for both
        g0b = Gcs(th.addresses[0][1])
        try:
            assert g0b.wait_heartbeat().get_srcSystem() == 1
            assert g0b.set_mode(9) == 0
            assert g0.wait("HEARTBEAT", lambda m: m.custom_mode == 9) is not None
        finally:
            g0b.close()
    finally:
        g1.close()


def test_four_drones_at_50x_fly_at_once():
    """A team's load: 4 vehicles at speedup 50, each flown by its own client at once."""
    from concurrent.futures import ThreadPoolExecutor

    th = EmulatorThread(EmulatorConfig(vehicles=4, base_port=0, speedup=50.0))
    th.start()

    def mission(i: int) -> tuple[float, float, float]:
        g = Gcs(th.addresses[i][1])
        try:
            assert g.wait_heartbeat().get_srcSystem() == i + 1
            # DISARM_DELAY 10 s is 0.2 s wall at 50x: give a loaded test machine more room
            g.mav.param_set_send(i + 1, 0, b"DISARM_DELAY", 60, M.MAV_PARAM_TYPE_INT8)
            assert g.recv("PARAM_VALUE", cond=lambda m: m.param_id == "DISARM_DELAY") is not None
            take_off(g, 6.0 + i)
            g.goto_local(10.0 * (i + 1), -5.0 * i, -(6.0 + i))
            m = g.wait(
                "LOCAL_POSITION_NED",
                lambda m: math.dist((m.x, m.y, m.z), (10.0 * (i + 1), -5.0 * i, -(6.0 + i))) < 0.3,
            )
            assert m is not None
            assert g.set_mode(9) == 0
            assert g.wait("HEARTBEAT", lambda m: not m.base_mode & 128, timeout=10) is not None
            return m.x, m.y, m.z
        finally:
            g.close()

    try:
        with ThreadPoolExecutor(4) as pool:
            ends = list(pool.map(mission, range(4)))
        assert len(ends) == 4
        assert all(not v.armed and v.landed for v in th.vehicles)
        assert th.emu.errors == []
    finally:
        th.stop()


def test_position_plus_velocity_setpoints_use_the_velocity_as_feed_forward():
    """A target moving at 3 m/s: position-only lags by metres, pos+vel does not.
    Driven directly on the simulated clock (a setpoint every 0.1 s), so load cannot skew it."""
    d = Direct()
    d.fly(10.0)
    speed = 3.0

    def chase(mask: int) -> float:
        v = d.v
        north0, t0 = v.n, v.t
        lags = []
        while v.t - t0 < 15.0:  # 15 simulated s, a setpoint every 0.1 s
            target = north0 + speed * (v.t - t0)
            d.local(target, 0.0, -10.0, mask=mask, vn=speed)
            d.run(0.1)
            if v.t - t0 > 10.0:  # steady state
                lags.append(north0 + speed * (v.t - t0) - v.n)
        return statistics.mean(lags)

    lag_pos = chase(0b110111111000)  # position only (3576)
    assert lag_pos > 2.0  # the position controller needs an error to move
    lag_ff = chase(0b110111000000)  # position + velocity
    assert abs(lag_ff) < 0.4
