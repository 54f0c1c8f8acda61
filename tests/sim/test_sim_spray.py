"""Spraying and failsafes over real sockets: ArduPilot's sprayer law, pump PWM, tank, GCS failsafe."""

from __future__ import annotations

import math

import pytest

from cropduster_sim.testing import (
    Direct,
    Gcs,
    HeartbeatThread,
    M,
    emulator_and_gcs,
    event_where,
    ready_gcs,
    spray_drone,
    take_off,
)

SPEEDUP = 20.0


@pytest.fixture
def flying():
    """One spray drone (the missions' configuration), its boot shortened to 10 s; yields
    (emulator thread, gcs)."""
    with emulator_and_gcs(SPEEDUP, boot_s=10.0, params=spray_drone()) as pair:
        yield pair


def set_param(g: Gcs, name: str, value: float) -> None:
    g.mav.param_set_send(1, 0, name.encode(), value, M.MAV_PARAM_TYPE_REAL32)
    m = g.recv("PARAM_VALUE", cond=lambda m: m.param_id == name)
    assert m is not None and m.param_value == pytest.approx(value)


def velocity(g: Gcs, vn: float, ve: float) -> None:
    g.mav.set_position_target_local_ned_send(
        0, 1, 0, M.MAV_FRAME_LOCAL_NED, 0b110111000111, 0, 0, 0, vn, ve, 0, 0, 0, 0, 0, 0
    )


def wait_sim(g: Gcs, v, seconds: float):
    """The first SERVO_OUTPUT_RAW stamped ``seconds`` of simulated time from now."""
    until_us = (v.t - v.t_boot + seconds) * 1e6
    m = g.wait("SERVO_OUTPUT_RAW", lambda m: m.time_usec > until_us)
    assert m is not None
    return m


def ardupilot_pump_pwm(speed_m_s: float, rate_pct: float, min_pct: float) -> float:
    """AC_Sprayer: pos = ground speed (cm/s) x SPRAY_PUMP_RATE, >= 100 x SPRAY_PUMP_MIN, of 10000."""
    pos = min(max(speed_m_s * 100.0 * rate_pct, 100.0 * min_pct), 10000.0)
    return 1000.0 + 1000.0 * pos / 10000.0


def test_sprayer_rate_follows_ground_speed():
    """AC_Sprayer's law on the spray-drone configuration (physics only: driven directly)."""
    d = Direct(params=spray_drone())
    d.v.params.set("SPRAY_PUMP_RATE", 15)
    d.v.params.set("SPRAY_PUMP_MIN", 5)
    d.fly(10.0)
    assert d.command(M.MAV_CMD_DO_SPRAYER, 1) == M.MAV_RESULT_ACCEPTED
    d.run(2.0)  # hovering (below SPRAY_SPEED_MIN = 1 m/s): the pump stays off
    assert d.v.servo[9] == 1000 and d.v.servo[10] == 1000
    vel = 0b110111000111
    for speed in (3.0, 4.5):
        for _ in range(40):  # a velocity stream (GUID_TIMEOUT is 3 s) until the speed holds
            d.local(0, 0, 0, mask=vel, vn=speed)
            d.run(0.5)
        assert d.v.ground_speed == pytest.approx(speed, abs=0.005)
        assert abs(d.v.servo[9] - ardupilot_pump_pwm(d.v.ground_speed, 15, 5)) <= 1
        assert d.v.servo[10] == 1300  # SPRAY_SPINNER
    for _ in range(10):  # stop: after the 1 s off delay the pump is off again
        d.local(0, 0, 0, mask=vel)
        d.run(0.5)
    assert d.v.servo[9] == 1000
    v = d.v
    assert v.sprayed_l > 0 and v.tank_l == pytest.approx(10.0 - v.sprayed_l)
    assert d.command(M.MAV_CMD_DO_SPRAYER, 0) == 0  # off keeps it off even when moving
    for _ in range(8):
        d.local(0, 0, 0, mask=vel, vn=4.0)
        d.run(0.5)
    assert d.v.ground_speed > 3.0 and d.v.servo[9] == 1000


def test_pump_pwm_sets_flow_and_tank_runs_dry(flying):
    th, g = flying
    set_param(g, "SIM_TANK_L", 0.6)
    set_param(g, "SIM_PUMP_LPS", 0.1)
    take_off(g, 10.0)
    v = th.vehicles[0]
    assert v.tank_l == pytest.approx(0.6)
    # half PWM (1500 us) = half flow: 0.05 L/s
    assert g.command(M.MAV_CMD_DO_SET_SERVO, 9, 1500) == 0
    wait_sim(g, v, 0.5)  # the new PWM is in effect
    t0, l0 = th.call(lambda: (v.t, v.sprayed_l))  # read on the emulator's thread: consistent
    wait_sim(g, v, 4.0)
    t1, l1 = th.call(lambda: (v.t, v.sprayed_l))
    assert (l1 - l0) / (t1 - t0) == pytest.approx(0.05, rel=1e-6)
    assert th.call(lambda: v.spray_fraction) == pytest.approx(0.5)
    # full flow until the tank is empty: the flow stops and says so; the PWM stays (the
    # autopilot knows nothing of the tank) and nothing is refused
    assert g.command(M.MAV_CMD_DO_SET_SERVO, 9, 2000) == 0
    assert g.wait_text("Sprayer: tank empty", timeout=10) is not None
    assert v.tank_l == 0 and v.sprayed_l == pytest.approx(0.6)
    assert g.command(M.MAV_CMD_DO_SPRAYER, 1) == M.MAV_RESULT_ACCEPTED
    assert th.call(lambda: v.spray_fraction) == 0


@pytest.mark.parametrize("mode", [6, 9])  # RTL, LAND
def test_spraying_goes_on_in_rtl_and_land_until_the_client_stops_it(flying, mode):
    # as ArduPilot: no interlock; the pump output keeps its PWM (SITL: servo 10 kept 1500 us
    # through RTL, LAND and disarm), so the planner must turn it off itself
    th, g = flying
    take_off(g, 10.0)
    assert g.command(M.MAV_CMD_DO_SET_SERVO, 9, 1800) == 0
    assert g.wait("SERVO_OUTPUT_RAW", lambda m: m.servo9_raw == 1800) is not None
    assert g.set_mode(mode) == 0
    v = th.vehicles[0]
    m = wait_sim(g, v, 2.0)
    assert m.servo9_raw == 1800 and th.call(lambda: v.spray_fraction) > 0.5
    assert g.command(M.MAV_CMD_DO_SET_SERVO, 9, 1000) == 0
    assert g.wait("SERVO_OUTPUT_RAW", lambda m: m.servo9_raw == 1000) is not None


def test_gcs_failsafe_rtl_sprays_on(flying):
    th, g = flying
    beats = HeartbeatThread(th.addresses[0][1]).start()  # beats even while this thread is busy
    set_param(g, "FS_GCS_ENABLE", 1)
    set_param(g, "FS_GCS_TIMEOUT", 30)  # 1.5 s wall: a busy test machine cannot trip it early
    take_off(g, 10.0)
    g.goto_local(30.0, 20.0, -10.0)
    assert g.wait("LOCAL_POSITION_NED", lambda m: math.hypot(m.x - 30, m.y - 20) < 0.5)
    assert g.command(M.MAV_CMD_DO_SPRAYER, 1) == 0
    velocity(g, 3.0, 0.0)
    assert g.wait("SERVO_OUTPUT_RAW", lambda m: m.servo9_raw > 1000) is not None
    v = th.vehicles[0]
    assert th.call(lambda: v.mode) == 4  # heartbeats keep it in GUIDED
    # the GCS goes silent: after FS_GCS_TIMEOUT (30 s) the copter RTLs, spraying on (ArduPilot
    # issue #23927: AC_Sprayer keeps running through an RTL failsafe)
    beats.close()
    hb = g.wait("HEARTBEAT", lambda m: m.custom_mode == 6, timeout=40 / SPEEDUP + 5)
    assert hb is not None
    assert g.wait_text("GCS Failsafe") is not None
    t_fs, (_n, _e, alt) = event_where(v, "gcs failsafe")
    assert alt > 9.0  # it was flying (recorded at the failsafe, not read later)
    ev = [(t, e) for t, e in list(v.events) if "RTL" in e]
    assert ev[0][0] == t_fs
    assert 30.0 <= t_fs - v.last_gcs_hb <= 30.2, ev  # FS_GCS_TIMEOUT after the last beat
    # (the 3 s velocity command had timed out: hovering, below SPRAY_SPEED_MIN, the pump had
    # paused) on the way home it is fast again, and AC_Sprayer pumps
    m = g.wait("SERVO_OUTPUT_RAW", lambda m: m.time_usec / 1e6 > t_fs and m.servo9_raw > 1000)
    assert m is not None and m.servo10_raw == 1300
    # it flies home, lands, disarms
    hb = g.wait(
        "HEARTBEAT", lambda m: not m.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED, timeout=120 / SPEEDUP + 5
    )
    assert hb is not None
    lp = g.recv("LOCAL_POSITION_NED")
    assert math.hypot(lp.x, lp.y) < 1.5 and abs(lp.z) < 0.05
    assert v.sprayed_l > 0 and v.spray_fraction == 0


def test_gcs_failsafe_needs_the_right_sysid(flying):
    """Heartbeats from a GCS whose id is not MAV_GCS_SYSID do not count (a classic pitfall)."""
    th, g = flying
    set_param(g, "MAV_GCS_SYSID", 250)
    set_param(g, "FS_GCS_ENABLE", 5)  # 5 = LAND
    other = Gcs(th.addresses[0][1], source_system=250)
    ours = HeartbeatThread(th.addresses[0][1]).start()  # id 255 beats, but is not MAV_GCS_SYSID
    try:
        ready_gcs(g)
        assert g.set_mode(4) == 0
        assert g.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == 0
        assert g.command(M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 10) == 0
        other.heartbeat()  # the configured GCS is seen once (now flying), then never again
        hb = g.wait("HEARTBEAT", lambda m: m.custom_mode == 9, timeout=20 / SPEEDUP + 5)
        assert hb is not None  # LAND, per FS_GCS_ENABLE = 5
        _t, (_n, _e, alt) = event_where(th.vehicles[0], "gcs failsafe")
        assert alt > 1.0  # it was flying when the failsafe hit (as recorded then)
    finally:
        ours.close()
        other.close()


def test_low_battery_failsafe_rtl_keeps_the_pump(flying):
    th, g = flying
    set_param(g, "BATT_CAPACITY", 200)  # mAh: ~20 A in the air uses it in ~36 s
    set_param(g, "BATT_LOW_MAH", 150)  # failsafe once less than 150 mAh remain
    set_param(g, "BATT_FS_LOW_ACT", 2)  # 2 = RTL
    take_off(g, 10.0)
    g.goto_local(25.0, 0.0, -10.0)
    assert g.command(M.MAV_CMD_DO_SET_SERVO, 9, 1800) == 0
    hb = g.wait("HEARTBEAT", lambda m: m.custom_mode == 6, timeout=30 / SPEEDUP + 5)
    assert hb is not None
    text = g.wait_text("Battery 1 is low")
    assert text is not None
    v = th.vehicles[0]
    used = float(text.split("used")[1].split("mAh")[0])
    assert 50 <= used <= 52  # it fired once 200 - 150 mAh were used (to within a tick)
    assert v.servo[9] == 1800 and v.spray_fraction > 0.5  # no interlock, as ArduPilot
    sys_status = g.recv("SYS_STATUS")
    assert sys_status.battery_remaining <= 75


def test_headwind_beyond_full_tilt_slows_the_ground_speed():
    """Physics only, so driven directly on the simulated clock (no socket timing)."""
    d = Direct()
    d.v.params.set("SIM_WIND_N", -10.0)  # air moving south at 10 m/s
    d.v.params.set("SIM_AIRSPEED_MAX", 12.0)
    d.fly(10.0)
    vel = 0b110111000111  # velocity only
    d.local(0, 0, 0, mask=vel, vn=5.0)  # north, into the wind: needs 15 m/s of air, gets 12
    speeds = []
    for _ in range(20):
        d.run(0.25)
        d.local(0, 0, 0, mask=vel, vn=5.0)
        speeds.append(d.v.vn)
    assert max(speeds[-8:]) == pytest.approx(2.0, abs=0.02)  # 12 - 10 m/s over the ground
    for _ in range(40):
        d.run(0.25)
        d.local(0, 0, 0, mask=vel, vn=-5.0)  # downwind: 5 m/s ground needs only 5 m/s of air
    assert d.v.vn == pytest.approx(-5.0, abs=0.01)
