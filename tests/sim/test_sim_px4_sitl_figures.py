"""The emulator's PX4 flavour against figures measured on PX4 SITL (v1.18.0-dev, SIH, speed
factor 1, `python bench/px4_differential.py probe`; sim/README.md#emulator-vs-px4-sitl): boot
mode, the offboard-loss failsafe, LAND to disarmed, the mode after the disarm and re-arming
there, and the parameter defaults the planner reads. Socket-free, on the simulated clock."""

from __future__ import annotations

import math

import pytest

from cropduster_sim.px4 import HOLD, OFFBOARD, PX4_AUTO, PX4_LAND, RETURN, Px4Vehicle
from cropduster_sim.testing import Direct, M

ALT_M = 5.0  # the probe's take-off altitude
# PX4 SITL's parameter defaults, read by PARAM_REQUEST_READ (ints decoded bytewise)
PX4_SITL_DEFAULTS = {
    "MIS_TAKEOFF_ALT": 2.5,
    "MPC_XY_VEL_MAX": 12.0,
    "MPC_XY_CRUISE": 5.0,
    "MPC_Z_VEL_MAX_UP": 3.0,
    "MPC_Z_VEL_MAX_DN": 1.5,
    "MPC_ACC_HOR": 3.0,
    "MPC_ACC_HOR_MAX": 5.0,
    "MPC_LAND_SPEED": 0.7,
    "COM_OF_LOSS_T": 1.0,
    "COM_OBL_RC_ACT": 0,
    "COM_DISARM_PRFLT": 10.0,
    "COM_DISARM_LAND": 2.0,
    "COM_DL_LOSS_T": 10,
    "NAV_DLL_ACT": 0,
    "RTL_RETURN_ALT": 30.0,
    "EKF2_DRAG_CTRL": 0,
}


def custom_mode(d: Direct) -> int:
    return d.v.heartbeat().custom_mode


def stream(d: Direct, secs: float, target: tuple[float, float, float]) -> None:
    """Position setpoints at 10 Hz for ``secs`` simulated seconds (GCS heartbeats at 1 Hz)."""
    for k in range(round(secs / 0.1)):
        if k % 10 == 0:
            d.heartbeat()
        d.local(*target)
        d.run(0.1)


def offboard_at(d: Direct, alt: float = ALT_M) -> tuple[float, float, float]:
    """Booted, armed in HOLD, taken off to ``alt``, then OFFBOARD over the take-off point."""
    d.run(d.v.cfg.boot_s + 0.5)
    assert d.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_ACCEPTED
    nan = math.nan
    assert d.command(M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, nan, nan, nan, d.v.home.alt_m + alt) == 0
    end = d.v.t + 30
    while d.v.px4_mode != (PX4_AUTO, HOLD):
        assert d.v.t < end
        d.run(0.5)
    target = (d.v.n, d.v.e, -alt)
    stream(d, 0.5, target)
    assert d.command(M.MAV_CMD_DO_SET_MODE, 1, OFFBOARD, 0) == M.MAV_RESULT_ACCEPTED
    stream(d, 2.0, target)
    return target


def test_px4_boots_in_hold():
    """PX4 SITL's first HEARTBEAT: custom_mode 0x3040000 (AUTO.LOITER, "Hold"), disarmed."""
    d = Direct(Px4Vehicle)
    assert custom_mode(d) == 0x3040000
    assert not d.v.armed


def test_the_parameter_defaults_the_planner_reads_are_px4_sitls():
    d = Direct(Px4Vehicle)
    assert {n: d.v.px4[n] for n in PX4_SITL_DEFAULTS} == pytest.approx(PX4_SITL_DEFAULTS)


def test_offboard_loss_returns_home_with_the_pump_on_and_offboard_resumes_with_the_stream():
    """PX4 SITL with the setpoints stopped in OFFBOARD: "Failsafe activated" 1.03 s after the
    last one (COM_OF_LOSS_T 1), RTL (0x5040000, COM_OBL_RC_ACT 0 without RC), climbing toward
    RTL_RETURN_ALT (+21 m in 9 s), the pump left at 2000 us; OFFBOARD again within 3 s of the
    stream's return."""
    d = Direct(Px4Vehicle)
    target = offboard_at(d)
    assert d.command(M.MAV_CMD_DO_SET_ACTUATOR, 1.0, *[math.nan] * 5, 0) == M.MAV_RESULT_ACCEPTED
    pump = d.v.outputs.pwm[d.v.outputs.pump]
    last, alt0 = d.v.last_setpoint_t, d.v.alt
    n = len(d.v.statustexts)
    d.run(3.0)
    failsafe = [(t, s) for t, _, s in d.v.statustexts[n:] if s == "Failsafe activated"]
    assert failsafe and 1.0 <= failsafe[0][0] - last <= 1.03 * 1.2
    assert d.v.px4_mode == (PX4_AUTO, RETURN) and custom_mode(d) == 0x5040000
    d.run(6.0)
    assert d.v.alt - alt0 == pytest.approx(21.0, rel=0.2)
    assert d.v.outputs.pwm[d.v.outputs.pump] == pump  # the failsafe leaves the pump as it was
    stream(d, 3.0, target)
    assert d.v.px4_mode == (OFFBOARD, 0)


def test_land_from_offboard_disarms_into_offboard_where_arming_is_denied_until_hold():
    """PX4 SITL, LAND from OFFBOARD at 4.5 m with the stream stopped: disarmed 13.2 s after the
    command ("Landing detected" after 11.0 s, "Disarmed by landing" 2.1 s later); then
    custom_mode 0x60000 (OFFBOARD) disarmed, an arm answered TEMPORARILY_REJECTED with
    "Arming denied: Resolve system health failures first" in two chunks; after HOLD it arms."""
    d = Direct(Px4Vehicle)
    offboard_at(d, 4.5)
    t0 = d.v.t
    nan = math.nan
    assert d.command(M.MAV_CMD_NAV_LAND, 0, 0, 0, nan, nan, nan, nan) == M.MAV_RESULT_ACCEPTED
    assert d.v.px4_mode == (PX4_AUTO, PX4_LAND)
    while d.v.armed:
        assert d.v.t - t0 < 60
        d.run(0.1)
    assert d.v.t - t0 == pytest.approx(13.2, rel=0.2)
    assert custom_mode(d) == 0x60000
    d.run(2.0)
    n = len(d.ch.out)
    assert d.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_TEMPORARILY_REJECTED
    chunks = [m for m in d.ch.out[n:] if m.get_type() == "STATUSTEXT"]
    assert [m.text for m in chunks] == ["Arming denied: Resolve system health failures firs", "t"]
    assert chunks[0].id == chunks[1].id != 0 and [m.chunk_seq for m in chunks] == [0, 1]
    assert not d.v.armed
    assert d.command(M.MAV_CMD_DO_SET_MODE, 1, PX4_AUTO, HOLD) == M.MAV_RESULT_ACCEPTED
    assert d.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_ACCEPTED


def test_an_offboard_position_step_of_20_m_takes_px4_sitls_time():
    """PX4 SITL, a position-only setpoint 20 m north in OFFBOARD at 5 m: within 1 m after
    3.98 and 3.97 s (its position loop to MPC_XY_VEL_MAX at MPC_ACC_HOR_MAX); within 20 %."""
    d = Direct(Px4Vehicle)
    n, e, down = offboard_at(d)
    t0, goal = d.v.t, (n + 20.0, e, down)
    while math.dist((d.v.n, d.v.e, d.v.d), goal) >= 1.0:
        assert d.v.t - t0 < 30
        stream(d, 0.1, goal)
    assert d.v.t - t0 == pytest.approx(3.97, rel=0.2)


def test_the_custom_mode_sequence_of_a_planner_flight_is_px4_sitls():
    """PX4 SITL's HEARTBEAT custom_mode from boot to the disarm after LAND: HOLD, TAKEOFF,
    HOLD, OFFBOARD, LAND, then OFFBOARD disarmed."""
    d = Direct(Px4Vehicle)
    seen = [custom_mode(d)]  # then the HEARTBEAT each mode change sends
    offboard_at(d)
    nan = math.nan
    assert d.command(M.MAV_CMD_NAV_LAND, 0, 0, 0, nan, nan, nan, nan) == M.MAV_RESULT_ACCEPTED
    d.run(30.0)
    for m in d.ch.of("HEARTBEAT"):
        if not seen or seen[-1] != m.custom_mode:
            seen.append(m.custom_mode)
    assert seen == [0x3040000, 0x2040000, 0x3040000, 0x60000, 0x6040000, 0x60000]
    assert not d.v.armed
