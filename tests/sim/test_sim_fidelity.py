"""The emulator against figures measured on real ArduCopter 4.7 SITL
(docs/autopilot-notes.md#arducopter).

Each test names the SITL figure it asserts (copter.parm defaults, --model +, speedup 1), within
20 %. Vehicles are driven directly (cropduster_sim.testing.Direct: no sockets,
no wall time), so the figures are in simulated seconds and do not depend on machine load.
"""

from __future__ import annotations

import math

import pytest

from cropduster.link.codec import mavlink as M
from cropduster_sim.testing import Direct

ACC = M.MAV_RESULT_ACCEPTED


def param_set(d: Direct, name: str, value: float) -> None:
    d.deliver(M.MAVLink_param_set_message(1, 1, name.encode(), value, M.MAV_PARAM_TYPE_REAL32))


# ---------------------------------------------------------------- parameters constrained at use
def test_absurd_nav_params_are_stored_and_the_copter_still_flies():
    # SITL: WPNAV_ACCEL = -100 and WPNAV_SPEED = 300 are stored and echoed, and a 25 m goto
    # still flies (6.3 s), with no exception in any tick
    d = Direct()
    d.fly(10.0)
    param_set(d, "WPNAV_ACCEL", -100.0)
    param_set(d, "WPNAV_SPEED", 300.0)
    echoed = {m.param_id: m.param_value for m in d.ch.of("PARAM_VALUE")}
    assert echoed["WPNAV_ACCEL"] == -100.0 and echoed["WPNAV_SPEED"] == 300.0  # as sent
    d.local(25.0, 0.0, -10.0)
    d.run(15.0)
    assert abs(d.v.n - 25.0) < 1.0 and d.v.ground_speed < 0.2


EXTREMES = (-1e38, -1.0, 0.0, 1e38)
USED = (
    "WPNAV_ACCEL",
    "WPNAV_SPEED",
    "WPNAV_SPEED_UP",
    "WPNAV_SPEED_DN",
    "LAND_SPEED",
    "LAND_ALT_LOW",
    "RTL_ALT",
    "RTL_SPEED",
    "BATT_CAPACITY",
    "BATT_LOW_MAH",
    "SIM_AIRSPEED_MAX",
    "SIM_TANK_L",
    "SIM_PUMP_LPS",
    "SIM_WIND_N",
    "SIM_WIND_E",
    "FENCE_RADIUS",
    "FENCE_ALT_MAX",
    "FS_GCS_TIMEOUT",
    "DISARM_DELAY",
    "SPRAY_PUMP_RATE",
    "SPRAY_SPINNER",
    "SERVO9_MIN",
    "SERVO9_MAX",
    "WPNAV_RADIUS",
)


@pytest.mark.parametrize("name", USED)
def test_no_parameter_value_breaks_the_tick(name):
    # whatever a parameter says, physics, timers and failsafes keep running
    # (Direct.run calls Vehicle.update directly, so any exception in the tick fails the test)
    for value in EXTREMES:
        d = Direct()
        d.fly(10.0)
        d.command(M.MAV_CMD_DO_SPRAYER, 1)
        d.local(20.0, 5.0, -8.0)
        param_set(d, name, value)
        d.run(1.0)
        d.command(M.MAV_CMD_DO_SET_MODE, 1, 6)  # RTL: climb, return, land
        d.run(3.0)
        # a 50 m/s wind beats any copter, and RTL_ALT 3 km (its upper limit) is a long climb
        if not name.startswith("SIM_WIND") and not (name == "RTL_ALT" and value > 0):
            for _ in range(400):
                if not d.v.armed:
                    break
                d.run(1.0)
            assert d.v.landed and not d.v.armed and math.hypot(d.v.n, d.v.e) < 3.0, (
                name,
                value,
                d.v.events[-3:],
            )
        for mid in (1, 24, 30, 32, 33, 36, 74, 147, 242):
            msg = d.v.build(mid)
            if msg is not None:
                msg.pack(d.gcs)  # every telemetry message still packs
        v = d.v
        assert all(map(math.isfinite, (v.n, v.e, v.d, v.vn, v.ve, v.vd, v.tank_l))), (name, value)


# ---------------------------------------------------------------- helpers
def run_until(d: Direct, pred, secs: float, step: float = 0.05) -> float:
    """Run until ``pred(vehicle)``; returns the simulated seconds it took (fails after secs)."""
    t0 = d.v.t
    while not pred(d.v):
        assert d.v.t - t0 < secs, "condition not reached"
        d.run(step)
    return d.v.t - t0


def within(value: float, sitl: float, rel: float = 0.2) -> bool:
    """The tolerance: the SITL figure +- 20 %."""
    return abs(value - sitl) <= rel * abs(sitl)


def guided_armed(d: Direct) -> None:
    d.run(max(0.0, d.v.cfg.boot_s + 0.1 - d.v.t))
    assert d.command(M.MAV_CMD_DO_SET_MODE, 1, 4) == ACC
    assert d.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == ACC


# ---------------------------------------------------------------- fence
def test_fence_ignores_an_outside_target_and_stops_a_velocity_at_radius_minus_margin():
    # SITL (circle fence 60 m, FENCE_MARGIN 2): a position target 100 m out is ignored without
    # a word; 5 m/s north is stopped by fence avoidance at 58.2 m, no breach, no RTL
    d = Direct()
    for name, value in (("FENCE_ENABLE", 1), ("FENCE_TYPE", 2), ("FENCE_RADIUS", 60)):
        d.v.params.set(name, value)
    d.fly(10.0)
    texts = len(d.v.statustexts)
    d.local(100.0, 0.0, -10.0)
    d.run(8.0)
    assert math.hypot(d.v.n, d.v.e) < 0.3 and d.v.mode == 4 and len(d.v.statustexts) == texts
    furthest = 0.0
    for _ in range(250):  # 25 s of a 10 Hz velocity stream
        d.local(0, 0, 0, mask=3527, vn=5.0)
        d.run(0.1)
        furthest = max(furthest, d.v.n)
    assert abs(furthest - 58.2) < 1.0 and abs(d.v.n - 58.0) < 1.0
    assert d.v.mode == 4 and not d.v.fence_breached and len(d.v.statustexts) == texts


def test_altitude_fence_uses_the_same_destination_check_and_avoidance():
    # AC_Fence::check_destination_within_fence covers FENCE_ALT_MAX too; AC_Avoid limits the
    # climb so the copter stops FENCE_MARGIN below it (the circle figure: 58.2 of 60 m)
    d = Direct()
    for name, value in (("FENCE_ENABLE", 1), ("FENCE_TYPE", 1), ("FENCE_ALT_MAX", 20)):
        d.v.params.set(name, value)
    d.fly(10.0)
    d.local(0.0, 0.0, -30.0)  # above the fence: ignored
    d.run(8.0)
    assert abs(d.v.alt - 10.0) < 0.2 and d.v.stats.ignored["setpoint_outside_fence"] == 1
    top = 0.0
    for _ in range(200):  # climb at 2 m/s, streamed
        d.local(0, 0, 0, mask=3527, vd=-2.0)
        d.run(0.1)
        top = max(top, d.v.alt)
    assert abs(top - 18.0) < 1.0 and not d.v.fence_breached and d.v.mode == 4


# ---------------------------------------------------------------- boot
def test_boot_starts_with_the_first_client_and_the_ekf_is_ready_41_s_later():
    # SITL: boots when the first client connects; HOME_POSITION from ~20 s, EKF flags 0x33F at
    # ~41 s; before that arming fails with "Arm: AHRS: waiting for home" and no
    # LOCAL_POSITION_NED is sent
    from cropduster_sim.emulator import DEFAULT_HOME
    from cropduster_sim.testing import RecordingChannel
    from cropduster_sim.vehicle import Vehicle, VehicleConfig

    v = Vehicle(VehicleConfig(1, DEFAULT_HOME))  # the default boot_s: SITL's
    assert v.cfg.boot_s == 41.0
    v.update(30.0)  # nobody connected yet: not booting
    ch = RecordingChannel()
    v.attach(ch)
    d = Direct()
    d.v, d.ch = v, ch
    assert d.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_FAILED
    assert v.statustexts[-1][2] == "Arm: AHRS: waiting for home"
    t_home = run_until(d, lambda v: ch.of("HOME_POSITION"), 60.0)
    assert within(t_home, 20.0)
    assert v.build(M.MAVLINK_MSG_ID_LOCAL_POSITION_NED) is None
    t_ekf = t_home + run_until(d, lambda v: v.build(M.MAVLINK_MSG_ID_EKF_STATUS_REPORT).flags == 0x33F, 60.0)
    assert within(t_ekf, 41.0, 0.05)
    assert v.build(M.MAVLINK_MSG_ID_LOCAL_POSITION_NED) is not None
    assert ch.of("GPS_GLOBAL_ORIGIN")


# ---------------------------------------------------------------- defaults, --params
def test_defaults_are_sitl_copter_parm_and_a_parm_file_makes_a_spray_drone(tmp_path):
    from cropduster_sim.params import read_parm
    from cropduster_sim.testing import spray_drone

    sitl = {
        "WPNAV_SPEED": 1000,
        "WPNAV_ACCEL": 250,
        "FENCE_RADIUS": 150,
        "FENCE_MARGIN": 2,
        "FS_GCS_ENABLE": 0,
        "SPRAY_ENABLE": 0,
        "SERVO9_FUNCTION": 0,
        "SERVO10_FUNCTION": 0,
        "RTL_ALT": 1500,
        "GUID_TIMEOUT": 3,
        "DISARM_DELAY": 10,
    }
    d = Direct()
    assert {k: d.v.params[k] for k in sitl} == sitl
    assert d.command(M.MAV_CMD_DO_SPRAYER, 1) == M.MAV_RESULT_FAILED  # SPRAY_ENABLE 0
    d = Direct(params=spray_drone())
    assert (d.v.params["SERVO9_FUNCTION"], d.v.params["SERVO10_FUNCTION"], d.v.params["SPRAY_ENABLE"]) == (
        22,
        23,
        1,
    )
    assert d.command(M.MAV_CMD_DO_SPRAYER, 1) == ACC
    bad = tmp_path / "bad.parm"
    bad.write_text("WPNAV_SPEED 500\nFENCE_RADIUS\n")
    with pytest.raises(ValueError, match="line 2 'FENCE_RADIUS'"):
        read_parm(bad)


# ---------------------------------------------------------------- motion timings
def test_takeoff_to_3_2_m_takes_6_3_s():
    d = Direct()
    guided_armed(d)
    assert d.command(M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 4.0) == ACC
    assert within(run_until(d, lambda v: v.alt >= 3.2, 20.0), 6.3)  # SITL: 6.3 s


def test_a_50_m_goto_takes_9_2_s_at_8_46_m_s_with_a_0_78_m_overshoot():
    d = Direct()
    d.fly(4.0)
    d.local(-35.36, -35.36, -4.0)  # 50 m south-west, as flown on SITL
    t0, peak, arrived, overshoot = d.v.t, 0.0, None, 0.0
    while d.v.t - t0 < 20.0:
        d.run(0.05)
        peak = max(peak, d.v.ground_speed)
        dist = math.hypot(d.v.n + 35.36, d.v.e + 35.36)
        if arrived is None and dist < 0.5:
            arrived = d.v.t - t0
        if d.v.n < -35.36:  # past the target
            overshoot = max(overshoot, dist)
    assert within(arrived, 9.2) and within(peak, 8.46) and within(overshoot, 0.78)


def test_rtl_from_25_m_climbs_to_15_m_home_12_2_s_touchdown_44_2_s_disarm_2_7_s_later():
    # SITL (from 25 m north at 10 m): climbs to RTL_ALT 15.0 m, over home at 12.2 s,
    # touchdown at 44.2 s, disarmed 2.7 s after touchdown
    d = Direct()
    d.fly(10.0)
    d.local(25.0, 0.0, -10.0)
    d.run(20.0)
    assert d.command(M.MAV_CMD_DO_SET_MODE, 1, 6) == ACC
    t0, top, t_home, t_down = d.v.t, 0.0, None, None
    while d.v.armed:
        assert d.v.t - t0 < 90.0, "RTL never disarmed"
        d.run(0.05)
        top = max(top, d.v.alt)
        if t_home is None and d.v.n < 0.3:
            t_home = d.v.t - t0
        if t_down is None and d.v.landed:
            t_down = d.v.t - t0
    assert abs(top - 15.0) < 0.3
    assert within(t_home, 12.2) and within(t_down, 44.2)
    assert within(d.v.t - t0 - t_down, 2.7)


def test_land_from_4_m_disarms_after_10_5_s():
    d = Direct()
    d.fly(4.0)
    assert d.command(M.MAV_CMD_DO_SET_MODE, 1, 9) == ACC
    assert within(run_until(d, lambda v: not v.armed, 30.0), 10.5)  # SITL: 10.5 s


# ---------------------------------------------------------------- yaw
def test_guided_faces_its_travel_and_body_offset_follows_the_heading():
    # SITL: after a 50 m move south-west the heading was 224.4 deg; then BODY_OFFSET_NED
    # "10 forward, 5 right" moved it -3.56 N, -10.64 E (and it turned to 251.6 deg)
    d = Direct()
    d.fly(4.0)
    d.local(-35.36, -35.36, -4.0)
    d.run(20.0)
    assert abs(math.degrees(d.v.yaw) % 360 - 224.4) < 3.0
    for mid, field, scale in (
        (M.MAVLINK_MSG_ID_ATTITUDE, "yaw", None),
        (M.MAVLINK_MSG_ID_VFR_HUD, "heading", 1.0),
        (M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, "hdg", 0.01),
    ):
        raw = getattr(d.v.build(mid), field)
        deg = math.degrees(raw) % 360 if scale is None else raw * scale
        assert abs(deg - 224.4) < 3.0, (mid, deg)
    n0, e0 = d.v.n, d.v.e
    d.local(10.0, 5.0, 0.0, frame=M.MAV_FRAME_BODY_OFFSET_NED)
    d.run(12.0)
    assert math.dist((d.v.n - n0, d.v.e - e0), (-3.56, -10.64)) < 0.5
    assert abs(math.degrees(d.v.yaw) % 360 - 251.6) < 3.0


# ---------------------------------------------------------------- stream stops
def test_a_stopped_pos_vel_stream_coasts_for_guid_timeout_and_velocity_brakes_without_backing():
    # SITL: a 2 m/s east position+velocity stream (3520) that stops flies on for GUID_TIMEOUT
    # (3 s) and ends 6.0 m past the last target; a 2 m/s velocity-only stream
    # that stops brakes and holds where it stopped (moved back 0.1 m at most)
    d = Direct()
    d.fly(10.0)
    e = 0.0
    for _ in range(100):
        e += 0.2
        d.local(0.0, e, -10.0, mask=3520, ve=2.0)
        d.run(0.1)
    d.run(15.0)
    assert within(d.v.e - e, 6.0)
    for _ in range(80):
        d.local(0, 0, 0, mask=3527, vn=2.0)
        d.run(0.1)
    furthest = d.v.n
    for _ in range(150):
        d.run(0.1)
        furthest = max(furthest, d.v.n)
    assert furthest - d.v.n <= 0.1 and d.v.ground_speed < 0.05


# ---------------------------------------------------------------- unsolicited traffic
def test_unsolicited_traffic_a_client_must_tolerate():
    # SITL: 32 PARAM_VALUEs in the first 3 s, TIMESYNC every 10 s, STAT_RUNTIME every 30 s,
    # GPS_GLOBAL_ORIGIN, "Arming motors" / "Disarming motors", "GCS Failsafe" at severity 4,
    # no reply to an unknown PARAM_SET, and a list of 1354 parameters
    d = Direct()
    d.run(3.0)
    assert len(d.ch.of("PARAM_VALUE")) == 32
    d.run(57.5)
    assert len([m for m in d.ch.of("TIMESYNC") if m.tc1 == 0]) == 6
    assert [m.param_id for m in d.ch.of("PARAM_VALUE")[32:]] == ["STAT_RUNTIME"] * 2
    assert d.ch.of("GPS_GLOBAL_ORIGIN")
    d.fly(5.0)
    d.v.params.set("FS_GCS_ENABLE", 1)
    d.heartbeat()
    d.run(6.0)
    texts = [(sev, s) for _t, sev, s in d.v.statustexts]
    assert (6, "Arming motors") in texts and (4, "GCS Failsafe") in texts
    run_until(d, lambda v: not v.armed, 90.0)
    assert d.v.statustexts[-1][2] == "Disarming motors"
    n = len(d.ch.out)
    param_set(d, "NO_SUCH_PARAM", 1.0)
    assert d.ch.out[n:] == []
    assert len(d.v.params) >= 1354


# ---------------------------------------------------------------- GCS failsafe
def test_gcs_failsafe_rtl_shows_in_a_heartbeat_5_0_s_after_the_last_gcs_heartbeat():
    d = Direct()
    d.v.params.set("FS_GCS_ENABLE", 1)
    d.fly(10.0)
    d.heartbeat()
    t_last = d.v.t
    n = len(d.ch.out)
    run_until(
        d, lambda v: any(m.get_type() == "HEARTBEAT" and m.custom_mode == 6 for m in d.ch.out[n:]), 10.0
    )
    assert abs(d.v.t - t_last - 5.0) <= 0.1  # SITL: 5.0 s (FS_GCS_TIMEOUT)


# ---------------------------------------------------------------- early setpoint
def test_a_setpoint_before_liftoff_ends_the_takeoff_and_the_copter_disarms_10_s_after_arming():
    d = Direct()
    guided_armed(d)
    t_arm = d.v.t
    assert d.command(M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 5.0) == ACC
    d.run(0.5)
    d.local(0.0, 0.0, -5.0)  # SITL: sent 0.5 s after the takeoff; the copter stays down
    run_until(d, lambda v: not v.armed, 20.0)
    assert d.v.alt == 0.0 and d.v.landed
    assert abs(d.v.t - t_arm - 10.0) < 0.2  # SITL: disarmed 10.0 s after arming
