"""The messages a vehicle reports, built from its state (HEARTBEAT, SYS_STATUS, positions, ...),
and what ArduCopter SITL sends unasked while it boots and runs (calibration PARAM_VALUEs,
TIMESYNC requests, STAT_RUNTIME). Builders only read the vehicle; the stream scheduler
(sim/streams.py) decides when they are sent.
"""

from __future__ import annotations

import itertools
import math
import time
from typing import TYPE_CHECKING

from cropduster.geo import degE7
from cropduster_sim.consts import AUTO, BRAKE, GUIDED, LAND, LOITER, RTL, M
from cropduster_sim.wind import wind, wind_cov

if TYPE_CHECKING:
    from cropduster_sim.view import VehicleView

EKF_READY_FLAGS = 0x33F
HOME_AT = 20.0 / 41.0  # fraction of the boot after which home is known (SITL: 20 s of 41)
BOOT_PARAMS = tuple(  # the calibration values SITL announces while it boots (32)
    [f"BARO{i}_GND_PRESS" for i in (1, 2)]
    + ["INS_GYR_ID", "INS_ACC_ID", "INS_GYR2_ID", "INS_ACC2_ID"]
    + [f"INS_GYR{s}OFFS_{a}" for s in ("", "2", "3") for a in "XYZ"]
    + ["INS_GYR1_CALTEMP", "INS_GYR2_CALTEMP", "INS_GYR3_ID", "EK3_SRC1_POSXY"]
    + [f"INS_ACC{s}OFFS_{a}" for s in ("", "2") for a in "XYZ"]
    + [f"INS_ACC{s}SCAL_{a}" for s in ("", "2") for a in "XYZ"][:5]
    + ["STAT_BOOTCNT", "MIS_TOTAL"]
)
GUIDED_FLAG_MODES = frozenset({GUIDED, AUTO, LOITER, RTL, LAND, BRAKE})


def heartbeat(v: VehicleView) -> object:
    """ArduCopter's HEARTBEAT: MANUAL_INPUT_ENABLED always (stick override), GUIDED_ENABLED
    in the auto modes; system_status BOOT, CRITICAL on any failsafe, STANDBY while landed,
    else ACTIVE (GCS_MAVLINK_Copter::vehicle_system_status)."""
    base = (
        M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        | M.MAV_MODE_FLAG_STABILIZE_ENABLED
        | M.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED
    )
    if v.mode in GUIDED_FLAG_MODES:
        base |= M.MAV_MODE_FLAG_GUIDED_ENABLED
    if v.armed:
        base |= M.MAV_MODE_FLAG_SAFETY_ARMED
    if not v.ekf_ready and v.t - v.t_boot < min(2.0, v.cfg.boot_s):
        status = M.MAV_STATE_BOOT
    elif v.gcs_failsafe or v.batt_failsafe or v.fence_breached:
        status = M.MAV_STATE_CRITICAL
    elif v.landed:
        status = M.MAV_STATE_STANDBY
    else:
        status = M.MAV_STATE_ACTIVE
    return M.MAVLink_heartbeat_message(
        M.MAV_TYPE_QUADROTOR, v.flavour.autopilot_type, base, v.flavour.custom_mode(v), status, 3
    )


def home_known(v: VehicleView) -> bool:
    """Home (and the EKF origin) set: SITL does it ~20 s into its ~41 s boot."""
    return v.t - v.t_boot >= HOME_AT * v.cfg.boot_s


def boot_ms(v: VehicleView) -> int:
    return int((v.t - v.t_boot) * 1000) & 0xFFFFFFFF


def sys_status(v: VehicleView):
    sensors = 0x3FFFFF if v.ekf_ready else 0x1F
    prearm = M.MAV_SYS_STATUS_PREARM_CHECK
    health = sensors | (prearm if v.armed or not v.prearm_failure() else 0)
    bat = v.battery
    return M.MAVLink_sys_status_message(
        sensors | prearm,
        sensors | prearm,
        health,
        200,
        int(bat.voltage() * 1000),
        int(bat.amps(v.armed, v.landed) * 100),
        int(bat.remaining_pct()),
        0,
        0,
        0,
        0,
        0,
        0,
    )


def gps_raw_int(v: VehicleView):
    lat, lon, alt = v.geodetic()
    b = v.body
    fix = 3 if v.t - v.t_boot >= 0.5 * v.cfg.boot_s else 1
    return M.MAVLink_gps_raw_int_message(
        int((v.t - v.t_boot) * 1e6),
        fix,
        degE7(lat),
        degE7(lon),
        int(alt * 1000),
        80,
        120,
        int(b.ground_speed * 100),
        int(math.degrees(math.atan2(b.ve, b.vn)) % 360 * 100),
        12 if fix == 3 else 4,
    )


def attitude(v: VehicleView):
    # small tilt in the direction of acceleration is not modelled; level attitude, yaw only
    y = v.body.yaw
    return M.MAVLink_attitude_message(
        boot_ms(v), 0.0, 0.0, math.atan2(math.sin(y), math.cos(y)), 0.0, 0.0, 0.0
    )


def local_position_ned(v: VehicleView):
    if not v.ekf_ready:
        return None  # SITL sends no LOCAL_POSITION_NED before the position estimate
    b = v.body
    return M.MAVLink_local_position_ned_message(boot_ms(v), b.n, b.e, b.d, b.vn, b.ve, b.vd)


def global_position_int(v: VehicleView):
    lat, lon, alt = v.geodetic()
    b = v.body
    hdg = int(math.degrees(b.yaw) % 360 * 100)
    return M.MAVLink_global_position_int_message(
        boot_ms(v),
        degE7(lat),
        degE7(lon),
        int(alt * 1000),
        int(v.alt_above_home * 1000),
        int(b.vn * 100),
        int(b.ve * 100),
        int(b.vd * 100),
        hdg,
    )


def servo_output_raw(v: VehicleView):
    s = v.outputs.pwm
    motors = 1000 if not v.armed else 1150 if v.landed else 1500
    mot = v.outputs.motor_chs
    out = [motors if ch in mot else s[ch] for ch in range(1, 17)]
    return M.MAVLink_servo_output_raw_message(int((v.t - v.t_boot) * 1e6) & 0xFFFFFFFF, 0, *out)


def mission_current(v: VehicleView):
    return v.auto.current_message()


def vfr_hud(v: VehicleView):
    b = v.body
    gs = b.ground_speed
    return M.MAVLink_vfr_hud_message(
        gs, gs, int(math.degrees(b.yaw) % 360), 0 if not v.armed else 50, v.geodetic()[2], -b.vd
    )


def position_target_local_ned(v: VehicleView):
    nav = v.nav
    tn, te, td = nav.tgt
    vn, ve, vd = nav.tgt_vel or (0.0, 0.0, 0.0)
    mask = 0b110111000000 if nav.tgt_vel is None else 0b110111000111
    return M.MAVLink_position_target_local_ned_message(
        boot_ms(v), M.MAV_FRAME_LOCAL_NED, mask, tn, te, td, vn, ve, vd, 0, 0, 0, v.body.yaw, 0
    )


def battery_status(v: VehicleView):
    bat = v.battery
    cells = [int(bat.voltage() * 1000 / 4)] * 4 + [65535] * 6
    return M.MAVLink_battery_status_message(
        0,
        M.MAV_BATTERY_FUNCTION_ALL,
        M.MAV_BATTERY_TYPE_LIPO,
        2500,
        cells,
        int(bat.amps(v.armed, v.landed) * 100),
        int(bat.consumed_mah),
        -1,
        int(bat.remaining_pct()),
    )


def autopilot_version(v: VehicleView):
    caps = (
        M.MAV_PROTOCOL_CAPABILITY_MISSION_FLOAT
        | M.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
        | M.MAV_PROTOCOL_CAPABILITY_MISSION_INT
        | M.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
        | M.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
        | M.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_GLOBAL_INT
        | M.MAV_PROTOCOL_CAPABILITY_MAVLINK2
        | M.MAV_PROTOCOL_CAPABILITY_MISSION_FENCE
    )
    return M.MAVLink_autopilot_version_message(
        caps, v.flavour.sw_version, 0, 0, 0, [0] * 8, [0] * 8, [0] * 8, 0, 0, v.sysid
    )


def ekf_status_report(v: VehicleView):
    if v.ekf_ready:
        flags, var = EKF_READY_FLAGS, 0.05
    elif v.t - v.t_boot < 0.3 * v.cfg.boot_s:
        flags, var = 0x400, 1.0
    else:
        flags, var = 0x1 | 0x2 | 0x4 | 0x20 | 0x80, 0.8
    return M.MAVLink_ekf_status_report_message(flags, var, var, var, var, 0.0)


def gps_global_origin(v: VehicleView):
    if not home_known(v):
        return None
    o = v.origin
    return M.MAVLink_gps_global_origin_message(degE7(o.lat_deg), degE7(o.lon_deg), int(o.alt_m * 1000), 0)


def home_position(v: VehicleView):
    if not home_known(v):
        return None
    h = v.home
    hn, he, hd = v.home_ned
    return M.MAVLink_home_position_message(
        degE7(h.lat_deg),
        degE7(h.lon_deg),
        int(h.alt_m * 1000),
        hn,
        he,
        hd,
        [1.0, 0.0, 0.0, 0.0],
        0.0,
        0.0,
        0.0,
    )


def extended_sys_state(v: VehicleView):
    climb_to = v.nav.climb_to
    if v.landed:
        state = M.MAV_LANDED_STATE_ON_GROUND
    elif climb_to is not None and v.alt < climb_to - 0.5:
        state = M.MAV_LANDED_STATE_TAKEOFF
    elif v.body.vd > 0.3 and v.mode in (LAND, RTL):
        state = M.MAV_LANDED_STATE_LANDING
    else:
        state = M.MAV_LANDED_STATE_IN_AIR
    return M.MAVLink_extended_sys_state_message(M.MAV_VTOL_STATE_MC, state)


def system_time(v: VehicleView):
    return M.MAVLink_system_time_message(int(time.time() * 1e6), boot_ms(v))


#: message id -> (the Vehicle method name that overrides it, the builder)
BUILDERS = {
    M.MAVLINK_MSG_ID_HEARTBEAT: ("_b_heartbeat", heartbeat),
    M.MAVLINK_MSG_ID_SYS_STATUS: ("_b_sys_status", sys_status),
    M.MAVLINK_MSG_ID_GPS_RAW_INT: ("_b_gps_raw_int", gps_raw_int),
    M.MAVLINK_MSG_ID_ATTITUDE: ("_b_attitude", attitude),
    M.MAVLINK_MSG_ID_LOCAL_POSITION_NED: ("_b_local_position_ned", local_position_ned),
    M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: ("_b_global_position_int", global_position_int),
    M.MAVLINK_MSG_ID_SERVO_OUTPUT_RAW: ("_b_servo_output_raw", servo_output_raw),
    M.MAVLINK_MSG_ID_MISSION_CURRENT: ("_b_mission_current", mission_current),
    M.MAVLINK_MSG_ID_VFR_HUD: ("_b_vfr_hud", vfr_hud),
    M.MAVLINK_MSG_ID_POSITION_TARGET_LOCAL_NED: ("_b_position_target_local_ned", position_target_local_ned),
    M.MAVLINK_MSG_ID_BATTERY_STATUS: ("_b_battery_status", battery_status),
    M.MAVLINK_MSG_ID_AUTOPILOT_VERSION: ("_b_autopilot_version", autopilot_version),
    M.MAVLINK_MSG_ID_EKF_STATUS_REPORT: ("_b_ekf_status_report", ekf_status_report),
    M.MAVLINK_MSG_ID_HOME_POSITION: ("_b_home_position", home_position),
    M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: ("_b_extended_sys_state", extended_sys_state),
    M.MAVLINK_MSG_ID_SYSTEM_TIME: ("_b_system_time", system_time),
    M.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN: ("_b_gps_global_origin", gps_global_origin),
    M.MAVLINK_MSG_ID_WIND: ("_b_wind", wind),
    M.MAVLINK_MSG_ID_WIND_COV: ("_b_wind_cov", wind_cov),
}


class Unsolicited:
    """What SITL sends unasked, checked every second: the boot's burst of calibration
    PARAM_VALUEs (32 in the first 3 s), a TIMESYNC request every 10 s, STAT_RUNTIME every
    30 s. A client must tolerate all of it."""

    def __init__(self, t0: float) -> None:
        self.reset(t0)

    def reset(self, t: float) -> None:
        self.next_t = t
        self.k = 0

    def update(self, v: VehicleView) -> None:
        if v.t < self.next_t:
            return
        up = v.t - v.t_boot
        k = self.k
        self.k += 1
        self.next_t = max(self.next_t + 1.0, v.t - 1.0)
        params = v.params
        if k < 3:
            for name in BOOT_PARAMS[k * len(BOOT_PARAMS) // 3 : (k + 1) * len(BOOT_PARAMS) // 3]:
                if name in params:
                    v.broadcast(params.param_value(name))
        if k % 10 == 9:
            v.broadcast(M.MAVLink_timesync_message(0, int(v.t * 1e9)))
        if k % 30 == 29 and "STAT_RUNTIME" in params:
            params.set("STAT_RUNTIME", int(up))
            v.broadcast(params.param_value("STAT_RUNTIME"))


_TEXT_IDS = itertools.count()  # chunked STATUSTEXT ids (1..65535), distinct per text


def statustexts(severity: int, text: str) -> list[object]:
    """STATUSTEXT of ``text``: one message up to 50 characters, else 50-character chunks of a
    fresh id numbered by chunk_seq (as PX4 and ArduPilot send a longer text)."""
    if len(text) <= 50:
        return [M.MAVLink_statustext_message(severity, text.encode("ascii"))]
    text_id = next(_TEXT_IDS) % 65535 + 1
    return [
        M.MAVLink_statustext_message(severity, text[at : at + 50].encode("ascii"), text_id, seq)
        for seq, at in enumerate(range(0, len(text), 50))
    ]
