"""The vehicle's telemetry: HEARTBEAT, the streamable messages built from its state, and the
per-client stream scheduler (plus the paced parameter list).

A mixin of sim.vehicle.Vehicle (reads its state; not used on its own). Streams exist only when a
client asks (SET_MESSAGE_INTERVAL, REQUEST_DATA_STREAM, REQUEST_MESSAGE), as on ArduPilot.
"""

from __future__ import annotations

import math
import time
from typing import TYPE_CHECKING

from cropduster.geo import degE7
from sim.consts import AUTO, BRAKE, GUIDED, LAND, LOITER, RTL, M
from sim.consts import clamp as _clamp
from sim.mission_proto import MISSION

if TYPE_CHECKING:
    from sim.vehicle import Channel

EKF_READY_FLAGS = 0x33F
HOME_AT = 20.0 / 41.0  # fraction of the boot after which home is known (SITL: 20 s of 41)
BOOT_PARAMS = tuple(  # the calibration values SITL announces while it boots (32)
    [f"BARO{i}_GND_PRESS" for i in (1, 2)] + ["INS_GYR_ID", "INS_ACC_ID", "INS_GYR2_ID",
                                              "INS_ACC2_ID"]
    + [f"INS_GYR{s}OFFS_{a}" for s in ("", "2", "3") for a in "XYZ"]
    + ["INS_GYR1_CALTEMP", "INS_GYR2_CALTEMP", "INS_GYR3_ID", "EK3_SRC1_POSXY"]
    + [f"INS_ACC{s}OFFS_{a}" for s in ("", "2") for a in "XYZ"]
    + [f"INS_ACC{s}SCAL_{a}" for s in ("", "2") for a in "XYZ"][:5] + ["STAT_BOOTCNT", "MIS_TOTAL"])
PARAMS_PER_TICK = 20  # PARAM_VALUEs per client per tick while a list request is served

# Streamable messages (id -> default interval s when a client asks with interval 0)
STREAMABLE = {
    M.MAVLINK_MSG_ID_HEARTBEAT: 1.0, M.MAVLINK_MSG_ID_SYS_STATUS: 1.0,
    M.MAVLINK_MSG_ID_GPS_RAW_INT: 1.0, M.MAVLINK_MSG_ID_ATTITUDE: 0.25,
    M.MAVLINK_MSG_ID_LOCAL_POSITION_NED: 0.25, M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: 0.25,
    M.MAVLINK_MSG_ID_SERVO_OUTPUT_RAW: 1.0, M.MAVLINK_MSG_ID_MISSION_CURRENT: 1.0,
    M.MAVLINK_MSG_ID_VFR_HUD: 1.0, M.MAVLINK_MSG_ID_POSITION_TARGET_LOCAL_NED: 1.0,
    M.MAVLINK_MSG_ID_BATTERY_STATUS: 1.0, M.MAVLINK_MSG_ID_AUTOPILOT_VERSION: 10.0,
    M.MAVLINK_MSG_ID_EKF_STATUS_REPORT: 1.0, M.MAVLINK_MSG_ID_HOME_POSITION: 5.0,
    M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: 1.0, M.MAVLINK_MSG_ID_SYSTEM_TIME: 1.0,
}
# REQUEST_DATA_STREAM groups as ArduPilot maps them
DATA_STREAMS = {
    M.MAV_DATA_STREAM_EXTENDED_STATUS: (1, 24, 42, 85, 245),
    M.MAV_DATA_STREAM_RC_CHANNELS: (36,),
    M.MAV_DATA_STREAM_POSITION: (33, 32),
    M.MAV_DATA_STREAM_EXTRA1: (30,),
    M.MAV_DATA_STREAM_EXTRA2: (74,),
    M.MAV_DATA_STREAM_EXTRA3: (147, 193, 2),
}
DATA_STREAMS[M.MAV_DATA_STREAM_ALL] = tuple(i for v in DATA_STREAMS.values() for i in v)


class TelemetryMixin:
    """Message builders and the stream scheduler of a Vehicle."""

    _builders: dict[int, str] = {}  # message id -> builder method name

    def emit(self, ch: Channel) -> None:
        """Send every stream of ``ch`` that is due. A late tick may send a stream twice so its
        rate holds on the simulated clock; a longer stall is skipped, never burst out."""
        t = self.t
        if ch.param_cursor is not None:
            i = ch.param_cursor
            for msg in self._param_list_values(i, i + PARAMS_PER_TICK):
                ch.send(msg)
            i += PARAMS_PER_TICK
            ch.param_cursor = i if i < self._param_count() else None
        for mid, s in ch.streams.items():
            if t >= s[1]:
                msg = self._emit_one(mid, ch)
                s[1] += s[0]
                if t >= s[1] and msg is not None and s[1] > t - s[0]:
                    ch.send(msg)  # one interval behind: catch up once
                    s[1] += s[0]
                if s[1] <= t:
                    s[1] = t + s[0]

    def _emit_one(self, mid: int, ch: Channel) -> object | None:
        """Build and send one stream's message; one that cannot be built or packed is counted
        (stats.errors "emit:ID") and skipped, so it never starves the client's other streams."""
        try:
            msg = self.build(mid)
            if msg is not None:
                ch.send(msg)
            return msg
        except Exception as exc:
            self.stats.errors[f"emit:{mid}:{type(exc).__name__}"] += 1
            return None

    def heartbeat(self) -> object:
        """ArduCopter's HEARTBEAT: MANUAL_INPUT_ENABLED always (stick override), GUIDED_ENABLED
        in the auto modes; system_status BOOT, CRITICAL on any failsafe, STANDBY while landed,
        else ACTIVE (GCS_MAVLINK_Copter::vehicle_system_status)."""
        base = M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | M.MAV_MODE_FLAG_STABILIZE_ENABLED | \
            M.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED
        if self.mode in (GUIDED, AUTO, LOITER, RTL, LAND, BRAKE):
            base |= M.MAV_MODE_FLAG_GUIDED_ENABLED
        if self.armed:
            base |= M.MAV_MODE_FLAG_SAFETY_ARMED
        if not self.ekf_ready and self.t - self.t_boot < min(2.0, self.cfg.boot_s):
            status = M.MAV_STATE_BOOT
        elif self.gcs_failsafe or self.batt_failsafe or self.fence_breached:
            status = M.MAV_STATE_CRITICAL
        elif self.landed:
            status = M.MAV_STATE_STANDBY
        else:
            status = M.MAV_STATE_ACTIVE
        return M.MAVLink_heartbeat_message(self.vehicle_type, self.autopilot_type, base,
                                           self._custom_mode(), status, 3)

    def _custom_mode(self) -> int:
        return self.mode

    def build(self, mid: int) -> object | None:
        """Construct message ``mid`` from the current state (None if we do not produce it)."""
        name = self._builders.get(mid)
        return None if name is None else getattr(self, name)()

    def _b_heartbeat(self):
        return self.heartbeat()

    def _b_sys_status(self):
        sensors = 0x3FFFFF if self.ekf_ready else 0x1F
        prearm = M.MAV_SYS_STATUS_PREARM_CHECK
        health = sensors | (prearm if self.armed or not self._prearm_failure() else 0)
        return M.MAVLink_sys_status_message(sensors | prearm, sensors | prearm, health, 200,
                                            int(self._voltage() * 1000), int(self._amps() * 100),
                                            int(self._remaining_pct()), 0, 0, 0, 0, 0, 0)

    def _amps(self) -> float:
        return 0.0 if not self.armed else 2.0 if self.landed else 20.0

    def _remaining_pct(self) -> float:
        cap = self.params["BATT_CAPACITY"]
        if cap <= 0:
            return -1.0  # unknown, as AP_BattMonitor reports without a capacity
        return _clamp(100.0 * (1.0 - self.consumed_mah / cap), 0.0, 100.0)

    def _b_gps_raw_int(self):
        lat, lon, alt = self.geodetic()
        fix = 3 if self.t - self.t_boot >= 0.5 * self.cfg.boot_s else 1
        return M.MAVLink_gps_raw_int_message(int((self.t - self.t_boot) * 1e6), fix, degE7(lat),
                                             degE7(lon), int(alt * 1000), 80, 120,
                                             int(self.ground_speed * 100),
                                             int(math.degrees(math.atan2(self.ve, self.vn)) % 360
                                                 * 100), 12 if fix == 3 else 4)

    def _b_attitude(self):
        # small tilt in the direction of acceleration is not modelled; level attitude, yaw only
        yaw = math.atan2(math.sin(self.yaw), math.cos(self.yaw))
        return M.MAVLink_attitude_message(self._boot_ms(), 0.0, 0.0, yaw, 0.0, 0.0, 0.0)

    def _b_local_position_ned(self):
        if not self.ekf_ready:
            return None  # SITL sends no LOCAL_POSITION_NED before the position estimate
        return M.MAVLink_local_position_ned_message(self._boot_ms(), self.n, self.e, self.d,
                                                    self.vn, self.ve, self.vd)

    def _b_global_position_int(self):
        lat, lon, alt = self.geodetic()
        hdg = int(math.degrees(self.yaw) % 360 * 100)
        return M.MAVLink_global_position_int_message(
            self._boot_ms(), degE7(lat), degE7(lon), int(alt * 1000),
            int(self.alt_above_home * 1000),
            int(self.vn * 100), int(self.ve * 100), int(self.vd * 100), hdg)

    def _b_servo_output_raw(self):
        s = self.servo
        motors = (1000 if not self.armed else 1150 if self.landed else 1500)
        mot = self._motor_chs
        out = [motors if ch in mot else s[ch] for ch in range(1, 17)]
        return M.MAVLink_servo_output_raw_message(int((self.t - self.t_boot) * 1e6) & 0xFFFFFFFF,
                                                  0, *out)

    def _b_mission_current(self):
        total = max(len(self.store[MISSION]), 1)
        state = (M.MISSION_STATE_ACTIVE if self.auto_running else
                 M.MISSION_STATE_NO_MISSION if total <= 1 else M.MISSION_STATE_NOT_STARTED)
        return M.MAVLink_mission_current_message(self.mission_seq, total, state, 0)

    def _b_vfr_hud(self):
        return M.MAVLink_vfr_hud_message(self.ground_speed, self.ground_speed,
                                         int(math.degrees(self.yaw) % 360),
                                         0 if not self.armed else 50, self.geodetic()[2],
                                         -self.vd)

    def _b_position_target_local_ned(self):
        tn, te, td = self.tgt
        vn, ve, vd = self.tgt_vel or (0.0, 0.0, 0.0)
        mask = 0b110111000000 if self.tgt_vel is None else 0b110111000111
        return M.MAVLink_position_target_local_ned_message(
            self._boot_ms(), M.MAV_FRAME_LOCAL_NED, mask, tn, te, td, vn, ve, vd, 0, 0, 0,
            self.yaw, 0)

    def _b_battery_status(self):
        cells = [int(self._voltage() * 1000 / 4)] * 4 + [65535] * 6
        return M.MAVLink_battery_status_message(
            0, M.MAV_BATTERY_FUNCTION_ALL, M.MAV_BATTERY_TYPE_LIPO, 2500, cells,
            int(self._amps() * 100), int(self.consumed_mah), -1, int(self._remaining_pct()))

    def _b_autopilot_version(self):
        caps = (M.MAV_PROTOCOL_CAPABILITY_MISSION_FLOAT | M.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
                | M.MAV_PROTOCOL_CAPABILITY_MISSION_INT | M.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
                | M.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
                | M.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_GLOBAL_INT
                | M.MAV_PROTOCOL_CAPABILITY_MAVLINK2 | M.MAV_PROTOCOL_CAPABILITY_MISSION_FENCE)
        return M.MAVLink_autopilot_version_message(
            caps, self._sw_version(), 0, 0, 0, [0] * 8, [0] * 8, [0] * 8, 0, 0, self.sysid)

    def _sw_version(self) -> int:
        return (4 << 24) | (5 << 16) | (0 << 8) | 255  # 4.5.0 official

    def _b_ekf_status_report(self):
        if self.ekf_ready:
            flags, var = EKF_READY_FLAGS, 0.05
        elif self.t - self.t_boot < 0.3 * self.cfg.boot_s:
            flags, var = 0x400, 1.0
        else:
            flags, var = 0x1 | 0x2 | 0x4 | 0x20 | 0x80, 0.8
        return M.MAVLink_ekf_status_report_message(flags, var, var, var, var, 0.0)

    def home_known(self) -> bool:
        """Home (and the EKF origin) set: SITL does it ~20 s into its ~41 s boot."""
        return self.t - self.t_boot >= HOME_AT * self.cfg.boot_s

    def _b_gps_global_origin(self):
        if not self.home_known():
            return None
        o = self.origin
        return M.MAVLink_gps_global_origin_message(degE7(o.lat_deg), degE7(o.lon_deg),
                                                   int(o.alt_m * 1000), 0)

    def _unsolicited(self) -> None:
        """What SITL sends unasked, every second checked: the boot's burst of calibration
        PARAM_VALUEs (32 in the first 3 s), a TIMESYNC request every 10 s, STAT_RUNTIME every
        30 s. A client must tolerate all of it."""
        up = self.t - self.t_boot
        k = self.unsolicited_k
        self.unsolicited_k += 1
        self.next_unsolicited = max(self.next_unsolicited + 1.0, self.t - 1.0)
        if k < 3:
            for name in BOOT_PARAMS[k * len(BOOT_PARAMS) // 3:(k + 1) * len(BOOT_PARAMS) // 3]:
                if name in self.params:
                    self.broadcast(self.params.param_value(name))
        if k % 10 == 9:
            self.broadcast(M.MAVLink_timesync_message(0, int(self.t * 1e9)))
        if k % 30 == 29 and "STAT_RUNTIME" in self.params:
            self.params.set("STAT_RUNTIME", int(up))
            self.broadcast(self.params.param_value("STAT_RUNTIME"))

    def _b_home_position(self):
        if not self.home_known():
            return None
        h = self.home
        hn, he, hd = self.home_ned
        return M.MAVLink_home_position_message(degE7(h.lat_deg), degE7(h.lon_deg),
                                               int(h.alt_m * 1000), hn, he, hd,
                                               [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0)

    def _b_extended_sys_state(self):
        if self.landed:
            state = M.MAV_LANDED_STATE_ON_GROUND
        elif self.climb_to is not None and self.alt < self.climb_to - 0.5:
            state = M.MAV_LANDED_STATE_TAKEOFF
        elif self.vd > 0.3 and self.mode in (LAND, RTL):
            state = M.MAV_LANDED_STATE_LANDING
        else:
            state = M.MAV_LANDED_STATE_IN_AIR
        return M.MAVLink_extended_sys_state_message(M.MAV_VTOL_STATE_MC, state)

    def _b_system_time(self):
        return M.MAVLink_system_time_message(int(time.time() * 1e6), self._boot_ms())


TelemetryMixin._builders = {
    M.MAVLINK_MSG_ID_HEARTBEAT: "_b_heartbeat",
    M.MAVLINK_MSG_ID_SYS_STATUS: "_b_sys_status",
    M.MAVLINK_MSG_ID_GPS_RAW_INT: "_b_gps_raw_int",
    M.MAVLINK_MSG_ID_ATTITUDE: "_b_attitude",
    M.MAVLINK_MSG_ID_LOCAL_POSITION_NED: "_b_local_position_ned",
    M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: "_b_global_position_int",
    M.MAVLINK_MSG_ID_SERVO_OUTPUT_RAW: "_b_servo_output_raw",
    M.MAVLINK_MSG_ID_MISSION_CURRENT: "_b_mission_current",
    M.MAVLINK_MSG_ID_VFR_HUD: "_b_vfr_hud",
    M.MAVLINK_MSG_ID_POSITION_TARGET_LOCAL_NED: "_b_position_target_local_ned",
    M.MAVLINK_MSG_ID_BATTERY_STATUS: "_b_battery_status",
    M.MAVLINK_MSG_ID_AUTOPILOT_VERSION: "_b_autopilot_version",
    M.MAVLINK_MSG_ID_EKF_STATUS_REPORT: "_b_ekf_status_report",
    M.MAVLINK_MSG_ID_HOME_POSITION: "_b_home_position",
    M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: "_b_extended_sys_state",
    M.MAVLINK_MSG_ID_SYSTEM_TIME: "_b_system_time",
    M.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN: "_b_gps_global_origin",
}
