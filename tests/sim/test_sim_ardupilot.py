"""ArduCopter fidelity checked on one Vehicle driven directly (no sockets, no wall time):
type_mask semantics, fence breach clearing, the spray interlock, commands' ACK policy."""

from __future__ import annotations

import math

import pytest

from cropduster.link.codec import mavlink as M
from cropduster_sim.mission_proto import FENCE, Item
from cropduster_sim.px4 import Px4Vehicle
from cropduster_sim.testing import Direct

ACC, TEMP = M.MAV_RESULT_ACCEPTED, M.MAV_RESULT_TEMPORARILY_REJECTED


def moving_north(d: Direct) -> tuple[float, float, float]:
    """Fly toward (30, 0, -10) for 2 s; return where the vehicle is then."""
    d.local(30.0, 0.0, -10.0)
    d.run(2.0)
    assert 0.5 < d.v.n < 20.0 and d.v.ground_speed > 1.0
    return d.v.n, d.v.e, d.v.alt


@pytest.mark.parametrize("mask", [3579, 3580, 3577])  # ignore x+y / z / x only, velocity ignored
def test_partial_position_mask_ignores_the_position_and_stops(mask):
    # ArduCopter: any position ignore bit drops the whole position; with velocity (and
    # acceleration) ignored too the input is invalid -> mode_guided.init(true): stop and hold
    d = Direct()
    d.fly(10.0)
    n0, e0, _ = moving_north(d)
    d.local(0.0, 0.0, -5.0, mask=mask)
    d.run(10.0)
    v = d.v
    assert abs(v.alt - 10.0) < 0.3  # z = -5 is not used even when its bit is clear
    assert n0 <= v.n < 20.0 and abs(v.e - e0) < 0.5  # braked, not on to 30 or back to 0
    assert v.ground_speed < 0.1
    assert v.stats.ignored["setpoint_invalid_mask"] == 1


def test_one_position_bit_with_velocity_is_a_velocity_command():
    d = Direct()
    d.fly(10.0)
    # ignore x only; velocity used: ArduCopter flies the velocity, y and z are not targets
    d.local(50.0, 50.0, -20.0, mask=0b110111000001, vn=1.0)
    d.run(2.5)
    d.local(50.0, 50.0, -20.0, mask=0b110111000001, vn=1.0)  # within GUID_TIMEOUT (3 s)
    d.run(2.5)
    assert d.v.vn == pytest.approx(1.0, abs=0.05)
    assert abs(d.v.e) < 0.1 and abs(d.v.alt - 10.0) < 0.1


def test_nan_in_a_used_field_and_bad_frames_stop_the_vehicle():
    d = Direct()
    d.fly(10.0)
    moving_north(d)
    d.local(0, 0, 0, mask=0b110111000111, vn=float("nan"))  # velocity used, NaN
    d.run(6.0)
    assert d.v.ground_speed < 0.1 and d.v.n < 20.0
    assert d.v.stats.ignored["setpoint_nan"] == 1
    moving_north(d)
    d.local(30.0, 0.0, -10.0, frame=M.MAV_FRAME_MISSION)  # unsupported frame: stop
    d.run(6.0)
    assert d.v.ground_speed < 0.1 and d.v.n < 28.0  # braked short of the 30 m target
    assert d.v.stats.ignored[f"setpoint_frame:{M.MAV_FRAME_MISSION}"] == 1


def test_global_int_latlon_range_and_terrain_frame():
    d = Direct()
    d.fly(10.0)
    moving_north(d)
    d.deliver(
        M.MAVLink_set_position_target_global_int_message(
            0, 1, 1, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, 3576, 950000000, 0, 10, 0, 0, 0, 0, 0, 0, 0, 0
        )
    )
    d.run(6.0)
    assert d.v.ground_speed < 0.1 and d.v.stats.ignored["setpoint_latlon"] == 1
    lat, lon, _ = d.v.home.to_geodetic(-8.0, 4.0, 0.0)  # 8 m west, 4 m north
    d.deliver(
        M.MAVLink_set_position_target_global_int_message(
            0,
            1,
            1,
            M.MAV_FRAME_GLOBAL_TERRAIN_ALT,
            3576,
            round(lat * 1e7),
            round(lon * 1e7),
            6.0,
            0,
            0,
            0,
            0,
            0,
            0,
            0,
            0,
        )
    )
    d.run(20.0)
    assert math.dist((d.v.n, d.v.e, d.v.alt), (4.0, -8.0, 6.0)) < 0.3


def fence_square(d: Direct, half: float = 25.0) -> None:
    h = d.v.home
    items = []
    for i, (e, n) in enumerate([(-half, -half), (half, -half), (half, half), (-half, half)]):
        lat, lon, _ = h.to_geodetic(e, n, 0.0)
        items.append(
            Item(
                1,
                1,
                i,
                0,
                M.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION,
                0,
                1,
                4,
                0,
                0,
                0,
                round(lat * 1e7),
                round(lon * 1e7),
                0,
                FENCE,
            )
        )
    d.v.store[FENCE] = items
    d.v._on_stored(FENCE)


def teleport(d: Direct, n: float, e: float, alt: float) -> None:
    """Put the vehicle somewhere at once (as a GPS glitch does): the only way across an
    enabled fence, since targets outside it are ignored and velocities stop short of it."""
    d.v.n, d.v.e, d.v.d = n, e, -alt
    d.v.vn = d.v.ve = d.v.vd = d.v.an = d.v.ae = d.v.ad = 0.0


def run_until(d: Direct, pred, secs: float) -> None:
    end = d.v.t + secs
    while not pred(d.v):
        assert d.v.t < end, "condition not reached"
        d.run(0.05)


def test_fence_breach_clears_when_back_inside_so_a_second_breach_acts_again():
    d = Direct()
    d.v.params.set("FENCE_ENABLE", 1)
    d.v.params.set("FENCE_TYPE", 4)
    fence_square(d)
    d.fly(10.0)
    d.local(60.0, 0.0, -10.0)  # outside the fence: ignored without a word (SITL)
    d.run(3.0)
    assert d.v.mode == 4 and d.v.ground_speed < 0.1
    assert d.v.stats.ignored["setpoint_outside_fence"] == 1
    teleport(d, 26.0, 0.0, 10.0)
    run_until(d, lambda v: v.mode == 6, 2.0)  # RTL at the breach
    assert d.v.fence_breached
    run_until(d, lambda v: not v.fence_breached, 20.0)  # back inside: cleared, still flying
    assert not d.v.landed and d.v.n < 25.0
    assert any(s == "fence breach cleared" for _t, s in d.v.events)
    assert d.command(M.MAV_CMD_DO_SET_MODE, 1, 4) == ACC
    teleport(d, 26.0, 0.0, 10.0)
    d.run(1.0)
    assert d.v.mode == 6  # the second breach triggered RTL again
    assert sum("Fence Breach" in s for _t, _sev, s in d.v.statustexts) == 2


def test_fence_breach_clears_on_disarm():
    d = Direct()
    d.v.params.set("FENCE_ENABLE", 1)
    d.v.params.set("FENCE_TYPE", 1)
    d.v.params.set("FENCE_ALT_MAX", 10)
    d.v.params.set("FENCE_ACTION", 2)  # LAND
    d.fly(8.0)
    teleport(d, 0.0, 0.0, 12.0)
    run_until(d, lambda v: v.fence_breached, 1.0)
    assert d.v.mode == 9
    d.run(60.0)
    assert not d.v.armed and d.v.landed
    assert not d.v.fence_breached


def test_circle_fence_rtl_and_give_up_land():
    d = Direct()
    for k, val in (("FENCE_ENABLE", 1), ("FENCE_TYPE", 2), ("FENCE_RADIUS", 40)):
        d.v.params.set(k, val)
    d.fly(10.0)
    teleport(d, 0.0, 45.0, 10.0)
    d.run(1.0)
    assert d.v.mode == 6 and any("Fence Breach: circle" in s for _t, _sv, s in d.v.statustexts)
    # more than 100 m outside when the breach is detected: LAND instead of RTL
    d2 = Direct()
    for k, val in (("FENCE_ENABLE", 1), ("FENCE_TYPE", 2), ("FENCE_RADIUS", 40)):
        d2.v.params.set(k, val)
    d2.fly(10.0)
    d2.v.n = 150.0  # teleported (as after a GPS glitch): 110 m outside at the next check
    d2.run(0.1)
    assert d2.v.mode == 9


def spraying_then(d: Direct) -> None:
    d.fly(10.0)
    assert d.command(M.MAV_CMD_DO_SET_SERVO, 9, 1800) == ACC
    d.run(1.0)
    assert d.v.spray_fraction > 0.5


@pytest.mark.parametrize("mode", [6, 9])  # RTL, LAND
def test_no_spray_interlock_a_pump_output_persists_through_rtl_land_and_disarm(mode):
    # SITL (ArduCopter 4.7): a DO_SET_SERVO output without a function kept its 1500 us through
    # RTL, LAND and disarm; turning the pump off is the planner's job
    d = Direct()
    spraying_then(d)
    assert d.command(M.MAV_CMD_DO_SET_SERVO, 10, 1500) == ACC
    assert d.command(M.MAV_CMD_DO_SET_MODE, 1, mode) == ACC
    d.run(1.0)
    assert d.v.servo[9] == 1800 and d.v.servo[10] == 1500 and d.v.spray_fraction > 0.5
    assert d.command(M.MAV_CMD_DO_SET_SERVO, 9, 2000) == ACC  # nothing is refused
    for _ in range(120):
        if not d.v.armed:
            break
        d.run(1.0)
    assert not d.v.armed and d.v.landed
    assert d.v.servo[9] == 2000 and d.v.servo[10] == 1500  # still on after disarm
    assert d.command(M.MAV_CMD_DO_SET_SERVO, 9, 1000) == ACC  # the client turns it off
    d.run(0.1)
    assert d.v.spray_fraction == 0


def test_sprayer_sprays_on_through_a_gcs_failsafe_rtl():
    # ArduPilot issue #23927: AC_Sprayer keeps spraying through an RTL failsafe (as long as
    # the ground speed is above SPRAY_SPEED_MIN); only the planner can prevent it
    d = Direct()
    for name, value in (
        ("SPRAY_ENABLE", 1),
        ("SERVO9_FUNCTION", 22),
        ("SERVO9_MIN", 1000),
        ("SERVO9_MAX", 2000),
    ):
        d.v.params.set(name, value)
    d.v._refresh_outputs()
    d.fly(10.0)
    d.v.params.set("FS_GCS_ENABLE", 1)
    d.heartbeat()
    d.local(60.0, 0.0, -10.0)
    assert d.command(M.MAV_CMD_DO_SPRAYER, 1) == ACC
    d.run(6.0)  # > FS_GCS_TIMEOUT of silence: RTL, on its way home at speed
    assert d.v.gcs_failsafe and d.v.mode == 6
    sprayed = []
    for _ in range(300):
        d.run(0.1)
        sprayed.append((d.v.rtl_stage, d.v.spray_fraction))
    assert any(st == "return" and f > 0 for st, f in sprayed)  # spraying on the way home


def test_empty_tank_stops_the_flow_but_refuses_nothing():
    d = Direct()
    d.v.params.set("SIM_TANK_L", 0.2)
    d.v._param_changed("SIM_TANK_L")
    spraying_then(d)
    d.run(3.0)
    assert d.v.tank_l == 0 and d.v.spray_fraction == 0
    assert any("tank empty" in s for _t, _sv, s in d.v.statustexts)
    assert d.command(M.MAV_CMD_DO_SET_SERVO, 9, 2000) == ACC


def test_px4_actuator_persists_through_return():
    d = Direct(cls=Px4Vehicle)
    d.run(1.2)
    v = d.v
    assert d.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == ACC
    assert d.command(M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, float("nan")) == ACC
    d.run(8.0)
    assert not v.landed
    assert d.command(M.MAV_CMD_DO_SET_ACTUATOR, 0.6) == ACC
    d.run(0.5)
    assert v.spray_fraction > 0.5
    assert d.command(M.MAV_CMD_NAV_RETURN_TO_LAUNCH) == ACC
    d.run(1.0)
    assert v.spray_fraction > 0.5  # no interlock: the planner turns the pump off
    assert d.command(M.MAV_CMD_DO_SET_ACTUATOR, -1.0) == ACC
    d.run(0.1)
    assert v.spray_fraction == 0


def test_do_set_home_moves_home_but_keeps_the_ekf_origin():
    d = Direct()
    d.fly(10.0)
    d.local(5.0, 5.0, -10.0)
    d.run(10.0)
    n0, e0 = d.v.n, d.v.e
    lat, lon, _ = d.v.origin.to_geodetic(0.0, 30.0, 0.0)  # 30 m north of the origin
    assert d.command(M.MAV_CMD_DO_SET_HOME, 0, 0, 0, 0, lat, lon, d.v.origin.alt_m) == ACC
    assert (d.v.n, d.v.e) == (n0, e0)  # LOCAL_NED does not jump
    d.ch.out.clear()
    assert d.command(M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_HOME_POSITION) == ACC
    hp = d.ch.of("HOME_POSITION")[-1]
    assert hp.x == pytest.approx(30.0, abs=0.5) and abs(hp.y) < 0.5
    lp = d.v.build(M.MAVLINK_MSG_ID_LOCAL_POSITION_NED)
    assert (lp.x, lp.y) == pytest.approx((n0, e0))
    assert d.command(M.MAV_CMD_NAV_RETURN_TO_LAUNCH) == ACC
    d.run(60.0)
    assert d.v.landed and math.hypot(d.v.n - 30.0, d.v.e) < 1.5  # RTL to the new home


def test_set_mode_message_gets_no_ack_and_the_heartbeat_shows_the_mode_at_once():
    # SITL (ArduCopter 4.7): SET_MODE (message 11) gets no COMMAND_ACK (MAV_CMD_DO_SET_MODE
    # does), and a HEARTBEAT with the new mode follows within ~20 ms (here: at once)
    d = Direct()
    d.run(1.5)
    n = len(d.ch.out)
    d.deliver(M.MAVLink_set_mode_message(1, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 4))
    d.deliver(M.MAVLink_set_mode_message(1, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 99))
    new = d.ch.out[n:]
    assert not [m for m in new if m.get_type() == "COMMAND_ACK"]
    assert [m.custom_mode for m in new if m.get_type() == "HEARTBEAT"] == [4]
    assert d.v.mode == 4


def test_force_arm_2989_and_force_disarm_21196():
    d = Direct(boot_s=30.0)
    d.run(3.0)
    d.v.set_mode(4)  # GUIDED before the estimate: arming fails ...
    assert d.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_FAILED
    assert d.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1, 21196) == M.MAV_RESULT_FAILED
    assert d.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1, 2989) == ACC  # ... unless forced
    assert d.v.armed
    d.v.landed = False  # in the air: disarm needs the force-disarm magic
    assert d.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 0, 2989) == M.MAV_RESULT_FAILED
    assert d.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 0, 21196) == ACC
    assert not d.v.armed


def test_takeoff_refused_before_position_ready_after_arming_in_stabilize():
    d = Direct(boot_s=30.0)
    d.run(3.0)  # no position estimate yet: SITL refuses to arm in any mode ...
    assert not d.v.ekf_ready
    assert d.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_FAILED
    assert any(s == "Arm: AHRS: waiting for home" for _t, _sv, s in d.v.statustexts)
    assert d.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1, 2989) == ACC  # ... unless forced
    assert d.command(M.MAV_CMD_DO_SET_MODE, 1, 4) == ACC  # GUIDED is accepted (as SITL)
    assert d.command(M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 10) == M.MAV_RESULT_FAILED
    assert d.v.landed and d.v.climb_to is None


def test_auto_on_the_ground_waits_for_mission_start():
    from cropduster_sim.mission_proto import MISSION

    d = Direct()
    d.run(1.5)
    h = d.v.home
    lat, lon, _ = h.to_geodetic(0.0, 20.0, 0.0)
    d.v.store[MISSION] = [
        d.v._home_item(),
        Item(1, 1, 1, 3, M.MAV_CMD_NAV_TAKEOFF, 0, 1, 0, 0, 0, 0, 0, 0, 8.0, MISSION),
        Item(
            1,
            1,
            2,
            3,
            M.MAV_CMD_NAV_WAYPOINT,
            0,
            1,
            0,
            0,
            0,
            0,
            round(lat * 1e7),
            round(lon * 1e7),
            8.0,
            MISSION,
        ),
    ]
    d.v._on_stored(MISSION)
    assert d.command(M.MAV_CMD_DO_SET_MODE, 1, 4) == ACC
    assert d.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == ACC
    assert d.command(M.MAV_CMD_DO_SET_MODE, 1, 3) == ACC
    d.run(3.0)
    assert d.v.landed and not d.v.auto_running and d.v.alt == 0
    assert d.command(M.MAV_CMD_MISSION_START) == ACC
    d.run(8.0)  # 3 s of spool-up, then the climb
    assert not d.v.landed and d.v.alt > 2.0


@pytest.mark.parametrize("cls", [None, Px4Vehicle])
def test_param_list_requests_are_drained_per_tick_and_coalesced(cls):
    d = Direct(cls=cls)
    for _ in range(500):  # one small packet's worth of requests each
        d.deliver(M.MAVLink_param_request_list_message(1, 0))
    assert d.ch.of("PARAM_VALUE") == []  # nothing sent synchronously
    d.v.emit(d.ch)
    first = d.ch.of("PARAM_VALUE")
    assert 0 < len(first) <= 20
    for _ in range(100):
        d.v.emit(d.ch)
    values = d.ch.of("PARAM_VALUE")
    count = values[0].param_count
    assert len(values) == count  # the 500 requests were coalesced into one list
    assert sorted(m.param_index for m in values) == list(range(count))


def test_set_message_interval_is_capped_at_50_hz_simulated():
    d = Direct()
    assert d.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_ATTITUDE, 1) == ACC
    d.command(M.MAV_CMD_GET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_ATTITUDE)
    assert d.ch.of("MESSAGE_INTERVAL")[-1].interval_us == 20000
    d.ch.out.clear()
    for _ in range(100):  # 1 simulated second in 10 ms steps
        d.v.update(d.v.t + 0.01)
        d.v.emit(d.ch)
    assert 45 <= len(d.ch.of("ATTITUDE")) <= 51


def test_px4_offboard_needs_a_fresh_stream_of_setpoints():
    from cropduster_sim.px4 import OFFBOARD

    d = Direct(cls=Px4Vehicle)
    d.run(1.2)
    assert d.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == ACC
    assert d.command(M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, float("nan")) == ACC
    d.run(8.0)
    assert d.command(M.MAV_CMD_DO_SET_MODE, 1, OFFBOARD, 0) == TEMP  # none at all
    d.local(5.0, 0.0, -5.0)
    d.run(0.6)
    assert d.command(M.MAV_CMD_DO_SET_MODE, 1, OFFBOARD, 0) == TEMP  # one, but 0.6 s old
    d.local(5.0, 0.0, -5.0)  # fresh, but 0.6 s after the one before: < 2 Hz
    assert d.command(M.MAV_CMD_DO_SET_MODE, 1, OFFBOARD, 0) == TEMP
    d.run(0.2)
    d.local(5.0, 0.0, -5.0)  # 0.2 s after the previous one: > 2 Hz
    assert d.command(M.MAV_CMD_DO_SET_MODE, 1, OFFBOARD, 0) == ACC
    assert d.v.px4_mode == (OFFBOARD, 0)


def test_heartbeat_flags_and_system_status_as_arducopter():
    d = Direct()
    d.run(1.5)
    hb = d.v.heartbeat()
    assert hb.base_mode & M.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED
    assert hb.system_status == M.MAV_STATE_STANDBY
    d.v.set_mode(4)
    d.run(0.1)
    assert d.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == ACC
    assert d.v.heartbeat().system_status == M.MAV_STATE_STANDBY  # armed but landed
    assert d.command(M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 5) == ACC
    d.run(4.0)  # spool-up, then off the ground
    assert d.v.heartbeat().system_status == M.MAV_STATE_ACTIVE
    d.v.params.set("FS_GCS_ENABLE", 7)  # 7: Brake (or Land)
    d.v.params.set("FS_GCS_TIMEOUT", 5)
    # any heartbeat type from MAV_GCS_SYSID counts (ArduPilot checks only the system id)
    d.deliver(M.MAVLink_heartbeat_message(M.MAV_TYPE_ONBOARD_CONTROLLER, 8, 0, 0, 0, 3))
    d.run(4.0)
    assert not d.v.gcs_failsafe
    d.run(2.0)
    assert d.v.gcs_failsafe and d.v.mode == 17  # BRAKE
    assert d.v.heartbeat().system_status == M.MAV_STATE_CRITICAL


def test_battery_failsafe_terminate_disarms():
    d = Direct()
    d.fly(5.0)
    d.v.params.set("BATT_FS_LOW_ACT", 5)
    d.v.params.set("BATT_CAPACITY", 200)
    d.v.params.set("BATT_LOW_MAH", 199)
    d.run(0.5)
    assert d.v.batt_failsafe and not d.v.armed


def test_param_set_stores_the_value_as_sent():
    d = Direct()
    d.deliver(M.MAVLink_param_set_message(1, 1, b"FS_GCS_TIMEOUT", 1.0, M.MAV_PARAM_TYPE_REAL32))
    d.deliver(M.MAVLink_param_set_message(1, 1, b"WPNAV_SPEED", 7.0, M.MAV_PARAM_TYPE_REAL32))
    got = {m.param_id: m.param_value for m in d.ch.of("PARAM_VALUE")}
    assert got == {"FS_GCS_TIMEOUT": 1.0, "WPNAV_SPEED": 7.0}  # below our nominal ranges
    d.deliver(M.MAVLink_param_set_message(1, 1, b"FENCE_ENABLE", 300.0, M.MAV_PARAM_TYPE_INT8))
    assert d.ch.of("PARAM_VALUE")[-1].param_value == 127  # what an INT8 can hold


def test_a_subclass_override_is_dispatched_without_re_registering():
    from cropduster_sim.vehicle import Vehicle

    class Mine(Vehicle):
        def _h_ping(self, msg, ch) -> None:
            self.event("my ping")

        def _c_do_set_servo(self, p, frame, ch) -> int:
            return M.MAV_RESULT_DENIED

        def _b_attitude(self):
            return M.MAVLink_attitude_message(0, 1.0, 0, 0, 0, 0, 0)

    d = Direct(cls=Mine)
    d.deliver(M.MAVLink_ping_message(0, 0, 0, 0))
    assert "my ping" in [e for _t, e in d.v.events]
    assert d.command(M.MAV_CMD_DO_SET_SERVO, 9, 1500) == M.MAV_RESULT_DENIED
    assert d.v.build(M.MAVLINK_MSG_ID_ATTITUDE).roll == 1.0


def test_px4_has_no_sprayer_command_and_ignores_request_data_stream():
    d = Direct(cls=Px4Vehicle)
    assert d.command(M.MAV_CMD_DO_SPRAYER, 1) == M.MAV_RESULT_UNSUPPORTED
    d.deliver(M.MAVLink_request_data_stream_message(1, 1, M.MAV_DATA_STREAM_POSITION, 4, 1))
    assert (
        M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT not in d.ch.streams
        or d.ch.streams[M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT][0] != 0.25
    )  # not the 4 Hz asked
    assert d.v.stats.ignored["unhandled:REQUEST_DATA_STREAM"] == 1
