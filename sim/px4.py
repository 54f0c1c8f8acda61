"""A PX4-flavoured vehicle for MAVSDK's PX4 path (``--autopilot px4``).

The flight physics, sprayer and missions are the ArduCopter vehicle's; what differs is what a PX4
client sees: HEARTBEAT autopilot 12 with PX4 main/sub modes in custom_mode, PX4 parameters (ints
encoded bytewise, as PX4 does), streams that run without being requested, NAV_TAKEOFF's altitude
as AMSL, DO_SET_ACTUATOR for the pump, and OFFBOARD: accepted only while position setpoints
stream at more than 2 Hz (simulated clock), left for HOLD when they stop for COM_OF_LOSS_T.
"""

from __future__ import annotations

import math
import struct
from collections import deque

from cropduster.link.codec import mavlink as M
from sim.consts import as_int as _i
from sim.params import INT32, REAL32, ParamTable, px4_specs
from sim.vehicle import (
    ACCEPTED,
    AUTO,
    FAILED,
    GUIDED,
    LAND,
    LOITER,
    RTL,
    STABILIZE,
    TEMP_REJECTED,
    Channel,
    Vehicle,
    VehicleConfig,
)

# PX4 main modes and AUTO sub modes
MANUAL, ALTCTL, POSCTL, PX4_AUTO, ACRO, OFFBOARD, STABILIZED = 1, 2, 3, 4, 5, 6, 7
READY, TAKEOFF, HOLD, MISSION, RETURN, PX4_LAND = 1, 2, 3, 4, 5, 6

#: (main, sub) -> the internal (ArduCopter) behaviour that flies it
BEHAVIOUR = {
    (MANUAL, 0): STABILIZE, (STABILIZED, 0): STABILIZE, (ACRO, 0): STABILIZE,
    (ALTCTL, 0): LOITER, (POSCTL, 0): LOITER,
    (PX4_AUTO, READY): LOITER, (PX4_AUTO, HOLD): LOITER, (PX4_AUTO, TAKEOFF): GUIDED,
    (PX4_AUTO, MISSION): AUTO, (PX4_AUTO, RETURN): RTL, (PX4_AUTO, PX4_LAND): LAND,
    (OFFBOARD, 0): GUIDED,
}
ARMABLE = {(ALTCTL, 0), (POSCTL, 0), (PX4_AUTO, HOLD), (PX4_AUTO, TAKEOFF), (PX4_AUTO, MISSION),
           (OFFBOARD, 0), (MANUAL, 0), (STABILIZED, 0), (PX4_AUTO, READY)}
# PX4 streams these without being asked (msg id -> interval s)
DEFAULT_STREAMS = {
    M.MAVLINK_MSG_ID_SYS_STATUS: 1.0, M.MAVLINK_MSG_ID_GPS_RAW_INT: 1.0,
    M.MAVLINK_MSG_ID_ATTITUDE: 0.1, M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: 0.2,
    M.MAVLINK_MSG_ID_LOCAL_POSITION_NED: 0.2, M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: 1.0,
    M.MAVLINK_MSG_ID_HOME_POSITION: 2.0, M.MAVLINK_MSG_ID_BATTERY_STATUS: 2.0,
    M.MAVLINK_MSG_ID_VFR_HUD: 1.0,
}
OFFBOARD_MIN_HZ = 2.0


def _bytewise(value: float, ptype: int) -> float:
    """PX4 sends integer parameters as their bits reinterpreted as a float."""
    if ptype == INT32:
        return struct.unpack("<f", struct.pack("<i", int(value)))[0]
    return value


def _from_bytewise(value: float, ptype: int) -> float:
    if ptype == INT32:
        return float(struct.unpack("<i", struct.pack("<f", value))[0])
    return value


class Px4Vehicle(Vehicle):
    """PX4 as MAVSDK sees it, on the shared flight model."""

    _auto_waits_on_ground = False  # PX4 starts a mission (takes off) when MISSION is entered

    autopilot_type = M.MAV_AUTOPILOT_PX4
    _ekf_ready_text = "[ekf2] GPS checks passed, using GPS"

    def __init__(self, cfg: VehicleConfig, t0: float = 0.0) -> None:
        super().__init__(cfg, t0)
        self.px4 = ParamTable(px4_specs(self.sysid))
        self.px4_mode = (PX4_AUTO, READY)
        self.mode = LOITER
        self.setpoint_times: deque[float] = deque(maxlen=64)
        self.last_setpoint_t: float | None = None
        self._sync_params()

    # ------------------------------------------------------------------ parameters
    def _sync_params(self) -> None:
        """Map the PX4 parameters onto the flight model's (ArduPilot units)."""
        p, q = self.px4, self.params
        q.set("WPNAV_SPEED", p["MPC_XY_CRUISE"] * 100)
        q.set("WPNAV_SPEED_UP", p["MPC_Z_VEL_MAX_UP"] * 100)
        q.set("WPNAV_SPEED_DN", p["MPC_Z_VEL_MAX_DN"] * 100)
        q.set("WPNAV_ACCEL", min(p["MPC_ACC_HOR"] * 100, 500))
        q.set("LAND_SPEED", p["MPC_LAND_SPEED"] * 100)
        q.set("LAND_ALT_LOW", 100)
        q.set("RTL_ALT", p["RTL_RETURN_ALT"] * 100)
        q.set("DISARM_DELAY", max(p["COM_DISARM_PRFLT"], 0))
        q.set("SIM_TANK_L", p["SIM_TANK_L"])
        q.set("SIM_PUMP_LPS", p["SIM_PUMP_LPS"])
        if not self.armed:
            self.tank_l = q["SIM_TANK_L"]

    def _px4_value(self, name: str) -> object:
        spec = self.px4.specs[name]
        return M.MAVLink_param_value_message(
            name.encode("ascii"), _bytewise(self.px4[name], spec.type), spec.type, len(self.px4),
            self.px4.index(name))

    def _param_list_values(self, start: int, stop: int) -> list:
        return [self._px4_value(n) for n in self.px4.names[start:stop]]

    def _param_count(self) -> int:
        return len(self.px4)

    def _h_param_request_read(self, msg, ch) -> None:
        if msg.param_index >= 0:
            if msg.param_index < len(self.px4):
                ch.send(self._px4_value(self.px4.names[msg.param_index]))
            return
        name = msg.param_id if isinstance(msg.param_id, str) else msg.param_id.decode()
        name = name.split("\x00", 1)[0]
        if name in self.px4:
            ch.send(self._px4_value(name))

    def _h_param_set(self, msg, ch) -> None:
        name = msg.param_id if isinstance(msg.param_id, str) else msg.param_id.decode()
        name = name.split("\x00", 1)[0]
        spec = self.px4.specs.get(name)
        if spec is None:
            self.stats.ignored["param_set:" + name] += 1
            return
        value = _from_bytewise(msg.param_value, spec.type if msg.param_type == INT32 else REAL32)
        if self.px4.set(name, value) is None:
            return
        self._sync_params()
        self.broadcast(self._px4_value(name))

    _mygcs_param = "MAV_SYS_ID"  # PX4 has no MAV_GCS_SYSID; GCS heartbeats are only recorded

    def _h_heartbeat(self, msg, ch) -> None:
        if msg.type == M.MAV_TYPE_GCS:
            self.last_gcs_hb = self.t

    # ------------------------------------------------------------------ streams
    def attach(self, ch: Channel) -> None:
        super().attach(ch)
        for mid, interval in DEFAULT_STREAMS.items():
            ch.streams.setdefault(mid, [interval, self.t])

    # ------------------------------------------------------------------ modes
    def _custom_mode(self) -> int:
        main, sub = self.px4_mode
        return (main << 16) | (sub << 24)

    def set_px4_mode(self, main: int, sub: int = 0, reason: str = "") -> bool:
        key = (main, sub if main == PX4_AUTO else 0)
        behaviour = BEHAVIOUR.get(key)
        if behaviour is None:
            return False
        if main == OFFBOARD and key != self.px4_mode and not self._setpoints_streaming():
            self.text(M.MAV_SEVERITY_CRITICAL, "Switching to Offboard rejected: no setpoints")
            return False
        if behaviour in (AUTO, LOITER, RTL) and not self.ekf_ready:
            self.text(M.MAV_SEVERITY_CRITICAL, "Mode switch rejected: no position estimate")
            return False
        if behaviour == AUTO and len(self.store[0]) <= 1:
            self.text(M.MAV_SEVERITY_CRITICAL, "Mode switch rejected: no mission")
            return False
        prev, prev_internal = self.px4_mode, self.mode
        if key == prev:
            return True
        self.px4_mode = key
        if behaviour != prev_internal:
            self.mode = -1  # make Vehicle.set_mode (re-)enter the behaviour
            if not super().set_mode(behaviour, reason):
                self.px4_mode, self.mode = prev, prev_internal
                return False
            if prev_internal == AUTO and behaviour != AUTO:
                self.auto_running = False
        self.event(f"px4 mode {prev}->{key} {reason}".strip())
        return True

    def set_mode(self, mode: int, reason: str = "") -> bool:
        """Internal (ArduCopter-numbered) requests from failsafes map onto PX4 modes."""
        px4 = {RTL: (PX4_AUTO, RETURN), LAND: (PX4_AUTO, PX4_LAND), LOITER: (PX4_AUTO, HOLD),
               AUTO: (PX4_AUTO, MISSION), GUIDED: (OFFBOARD, 0), STABILIZE: (STABILIZED, 0)}
        target = px4.get(mode)
        if target is None:
            return super().set_mode(mode, reason)
        return self.set_px4_mode(*target, reason=reason)

    def _h_set_mode(self, msg, ch) -> None:
        """PX4 turns SET_MODE into a DO_SET_MODE vehicle command and acks that (command 176)."""
        ok = False
        if msg.base_mode & M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            cm = msg.custom_mode
            ok = self.set_px4_mode((cm >> 16) & 0xFF, (cm >> 24) & 0xFF)
        ch.send(M.MAVLink_command_ack_message(M.MAV_CMD_DO_SET_MODE,
                                              ACCEPTED if ok else TEMP_REJECTED, 0, 0,
                                              msg.get_srcSystem(), msg.get_srcComponent()))

    def _c_do_set_mode(self, p, frame, ch) -> int:
        if not _i(p[0]) & M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            return FAILED
        return ACCEPTED if self.set_px4_mode(_i(p[1]), _i(p[2])) else TEMP_REJECTED

    def _prearm_failure(self) -> str:
        if self.t - self.t_boot < min(2.0, self.cfg.boot_s):
            return "Preflight Fail: sensors not ready"
        if self.px4_mode not in ARMABLE:
            return "Arming denied: mode not armable"
        if not self.ekf_ready:
            return "Preflight Fail: no valid position estimate"
        return ""

    def _on_armed(self) -> None:
        if self.px4_mode == (PX4_AUTO, MISSION):
            self._auto_start()

    # ------------------------------------------------------------------ commands
    def _c_takeoff(self, p, frame, ch) -> int:
        """PX4: NAV_TAKEOFF param7 is AMSL; NaN means MIS_TAKEOFF_ALT above home."""
        if not self.armed or not self.landed or not self.ekf_ready:
            return FAILED
        alt = p[6]
        rel = alt - self.home.alt_m if math.isfinite(alt) else self.px4["MIS_TAKEOFF_ALT"]
        if rel <= 0:
            rel = self.px4["MIS_TAKEOFF_ALT"]
        if not self.set_px4_mode(PX4_AUTO, TAKEOFF):
            return FAILED
        self.climb_to = float(rel)
        self.tgt = (self.n, self.e, -float(rel))
        self.tgt_vel = None
        self.landed = False
        self.event(f"takeoff {rel:.1f}")
        return ACCEPTED

    def _c_do_set_actuator(self, p, frame, ch) -> int:
        """DO_SET_ACTUATOR p1 (-1..1, NaN = unchanged) drives the pump output."""
        v = p[0]
        if math.isfinite(v):
            ch = self.pump_servo
            lo, hi = self._ranges[ch]
            frac = (max(-1.0, min(1.0, v)) + 1.0) / 2.0
            self.servo[ch] = int(round(lo + frac * (hi - lo)))
        return ACCEPTED

    # ------------------------------------------------------------------ offboard
    def _accepts_setpoints(self) -> bool:
        return self.px4_mode == (OFFBOARD, 0)

    def _record_setpoint(self) -> None:
        self.setpoint_times.append(self.t)
        self.last_setpoint_t = self.t

    def _setpoints_streaming(self) -> bool:
        """Setpoints arrive faster than OFFBOARD_MIN_HZ: the last one is fresher than 1/2 s and
        came less than 1/2 s after the one before. A single fresh setpoint counts as a stream
        starting: PX4's commander only checks that offboard_control_mode is fresh, and MAVSDK's
        documented set-then-start sequence sends exactly one before OFFBOARD is requested (a
        two-setpoint rule makes MAVSDK's Offboard.start() fail with COMMAND_DENIED)."""
        ts = self.setpoint_times
        period = 1.0 / OFFBOARD_MIN_HZ
        if not ts or self.t - ts[-1] >= period:
            return False
        return len(ts) < 2 or ts[-1] - ts[-2] < period

    def _h_set_position_target_local_ned(self, msg, ch) -> None:
        self._record_setpoint()
        super()._h_set_position_target_local_ned(msg, ch)

    def _h_set_position_target_global_int(self, msg, ch) -> None:
        self._record_setpoint()
        super()._h_set_position_target_global_int(msg, ch)

    def _timers(self) -> None:
        super()._timers()
        if self.px4_mode == (PX4_AUTO, TAKEOFF) and self.climb_to is not None and \
                self.alt >= self.climb_to - 0.3:
            self.climb_to = None
            self.set_px4_mode(PX4_AUTO, HOLD, "takeoff complete")
        if self.px4_mode == (OFFBOARD, 0) and self.last_setpoint_t is not None and \
                self.t - self.last_setpoint_t > self.px4["COM_OF_LOSS_T"]:
            self.text(M.MAV_SEVERITY_CRITICAL, "Failsafe activated: offboard signal lost")
            if self.landed or not self.set_px4_mode(PX4_AUTO, HOLD, "offboard lost"):
                self.set_px4_mode(PX4_AUTO, PX4_LAND, "offboard lost")

    def _sw_version(self) -> int:
        return (1 << 24) | (15 << 16) | (0 << 8) | 255  # PX4 1.15.0 release


# handlers are looked up by method name, so the overrides above are used without re-registering;
# only commands the ArduPilot flavour does not know are added
Px4Vehicle._commands = dict(Vehicle._commands)
Px4Vehicle._commands[M.MAV_CMD_DO_SET_ACTUATOR] = "_c_do_set_actuator"
del Px4Vehicle._commands[M.MAV_CMD_DO_SPRAYER]  # PX4 has no sprayer command: UNSUPPORTED
# PX4 ignores the deprecated REQUEST_DATA_STREAM (streams are SET_MESSAGE_INTERVAL only)
Px4Vehicle._handlers = {k: v for k, v in Vehicle._handlers.items() if k != "REQUEST_DATA_STREAM"}
