"""The PX4 flavour (``--autopilot px4``): what MAVSDK's PX4 path sees, on the same vehicle parts.

HEARTBEAT autopilot 12 with PX4 main/sub modes in custom_mode (each flown by an ArduCopter
behaviour), PX4 parameters (ints encoded bytewise, as PX4 does) mapped onto the flight model's,
streams that run without being requested, NAV_TAKEOFF's altitude as AMSL then HOLD,
DO_SET_ACTUATOR for the pump, no DO_SPRAYER, and OFFBOARD: accepted only while position
setpoints stream at more than 2 Hz (simulated clock), left for COM_OBL_RC_ACT's failsafe (RTL
without RC) after COM_OF_LOSS_T and resumed when the stream returns. After a disarm the mode
is the last one asked for that allows arming; arming in OFFBOARD without a stream, or in RTL or
LAND, is denied with PX4's text (sim/README.md#emulator-vs-px4-sitl).
"""

from __future__ import annotations

import math
import struct
from collections import deque
from typing import TYPE_CHECKING

from cropduster.link.codec import mavlink as M
from cropduster_sim.consts import (
    ACCEPTED,
    AUTO,
    FAILED,
    GUIDED,
    LAND,
    LOITER,
    RTL,
    STABILIZE,
    TEMP_REJECTED,
    MavMessage,
    Mode,
    Params,
)
from cropduster_sim.consts import as_int as _i
from cropduster_sim.flavour import ArduPilot, param_name
from cropduster_sim.params import INT32, REAL32, ParamTable, px4_specs
from cropduster_sim.vehicle import Vehicle, VehicleConfig

if TYPE_CHECKING:
    from collections.abc import Callable

    from cropduster_sim.channel import Channel
    from cropduster_sim.view import VehicleView

# PX4 main modes and AUTO sub modes
MANUAL, ALTCTL, POSCTL, PX4_AUTO, ACRO, OFFBOARD, STABILIZED = 1, 2, 3, 4, 5, 6, 7
READY, TAKEOFF, HOLD, MISSION, RETURN, PX4_LAND = 1, 2, 3, 4, 5, 6

#: (main, sub) -> the internal (ArduCopter) behaviour that flies it
BEHAVIOUR = {
    (MANUAL, 0): STABILIZE,
    (STABILIZED, 0): STABILIZE,
    (ACRO, 0): STABILIZE,
    (ALTCTL, 0): LOITER,
    (POSCTL, 0): LOITER,
    (PX4_AUTO, READY): LOITER,
    (PX4_AUTO, HOLD): LOITER,
    (PX4_AUTO, TAKEOFF): GUIDED,
    (PX4_AUTO, MISSION): AUTO,
    (PX4_AUTO, RETURN): RTL,
    (PX4_AUTO, PX4_LAND): LAND,
    (OFFBOARD, 0): GUIDED,
}
#: internal requests (failsafes, NAV_LAND/RTL commands) -> the PX4 mode that flies them
FOR_BEHAVIOUR = {
    RTL: (PX4_AUTO, RETURN),
    LAND: (PX4_AUTO, PX4_LAND),
    LOITER: (PX4_AUTO, HOLD),
    AUTO: (PX4_AUTO, MISSION),
    GUIDED: (OFFBOARD, 0),
    STABILIZE: (STABILIZED, 0),
}
ARMABLE = {
    (ALTCTL, 0),
    (POSCTL, 0),
    (PX4_AUTO, HOLD),
    (PX4_AUTO, TAKEOFF),
    (PX4_AUTO, MISSION),
    (OFFBOARD, 0),
    (MANUAL, 0),
    (STABILIZED, 0),
    (PX4_AUTO, READY),
}
# PX4 streams these without being asked (msg id -> interval s)
DEFAULT_STREAMS = {
    M.MAVLINK_MSG_ID_SYS_STATUS: 1.0,
    M.MAVLINK_MSG_ID_GPS_RAW_INT: 1.0,
    M.MAVLINK_MSG_ID_ATTITUDE: 0.1,
    M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: 0.2,
    M.MAVLINK_MSG_ID_LOCAL_POSITION_NED: 0.2,
    M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: 1.0,
    M.MAVLINK_MSG_ID_HOME_POSITION: 2.0,
    M.MAVLINK_MSG_ID_BATTERY_STATUS: 2.0,
    M.MAVLINK_MSG_ID_VFR_HUD: 1.0,
    M.MAVLINK_MSG_ID_SERVO_OUTPUT_RAW: 0.1,  # PX4 SITL: 9.9 Hz, the pump's readback (sim/README.md)
    M.MAVLINK_MSG_ID_WIND_COV: 0.1,  # PX4 SITL's onboard link: 9.4 Hz, only with drag fusion (sim/wind.py)
}
OFFBOARD_MIN_HZ = 2.0
# PX4's modes that prevent arming (mode_req_prevent_arming): the commander's health check
# fails and it answers TEMPORARILY_REJECTED with this text, in two STATUSTEXT chunks (PX4 SITL)
PREVENTS_ARMING = frozenset({(PX4_AUTO, RETURN), (PX4_AUTO, PX4_LAND)})
ARMING_DENIED = "Arming denied: Resolve system health failures first"
# COM_OBL_RC_ACT -> the offboard-loss failsafe's mode; 0-2 fall back to a manual mode, which
# without RC (the planner's case) is RTL, as PX4 SITL flew it
OFFBOARD_LOSS_MODE = {3: (PX4_AUTO, RETURN), 4: (PX4_AUTO, PX4_LAND), 5: (PX4_AUTO, HOLD)}
# PX4 SITL (SIH) from touchdown to "Landing detected" in LAND: 11.0 s after NAV_LAND at 4.5 m,
# of which ~6.7 s descend at MPC_LAND_SPEED; COM_DISARM_LAND follows
LAND_DETECT_S = 4.3


def _bytewise(value: float, ptype: int) -> float:
    """PX4 sends integer parameters as their bits reinterpreted as a float."""
    if ptype == INT32:
        return struct.unpack("<f", struct.pack("<i", int(value)))[0]
    return value


def _from_bytewise(value: float, ptype: int) -> float:
    if ptype == INT32:
        return float(struct.unpack("<i", struct.pack("<f", value))[0])
    return value


class Px4(ArduPilot):
    """PX4 1.15 as MAVSDK sees it: its modes, parameters, pre-arm texts and commands."""

    autopilot_type = M.MAV_AUTOPILOT_PX4
    sw_version = (1 << 24) | (15 << 16) | (0 << 8) | 255  # PX4 1.15.0 release
    ekf_ready_text = "[ekf2] GPS checks passed, using GPS"
    auto_waits_on_ground = False  # PX4 starts a mission (takes off) when MISSION is entered
    ignored_messages = frozenset({"REQUEST_DATA_STREAM"})  # deprecated: PX4 ignores it
    initial_mode = LOITER
    arm_refused = TEMP_REJECTED  # PX4's commander on a failed arming check

    def __init__(self, system_id: int) -> None:
        self.px4 = ParamTable(px4_specs(system_id))
        self.mode: tuple[int, int] = (PX4_AUTO, HOLD)  # PX4 SITL boots in HOLD (0x3040000)
        # the mode last asked for by a client, and the one PX4 returns to after a disarm (the
        # last asked for that allows arming and is no take-off: UserModeIntention)
        self.intent: tuple[int, int] = (PX4_AUTO, HOLD)
        self.after_disarm: tuple[int, int] = (PX4_AUTO, HOLD)
        self.offboard_failsafe = False  # in the offboard-loss failsafe, back when the stream is
        self.setpoint_times: deque[float] = deque(maxlen=64)
        self.last_setpoint_t: float | None = None

    def bind(self, v: VehicleView) -> None:
        self._sync_params(v)

    def commands(self) -> dict[int, Callable[..., int] | None]:
        return {
            M.MAV_CMD_DO_SET_ACTUATOR: do_set_actuator,
            M.MAV_CMD_DO_SPRAYER: None,
        }  # PX4 has no sprayer command: UNSUPPORTED

    # ------------------------------------------------------------------ parameters
    def _sync_params(self, v: VehicleView) -> None:
        """Map the PX4 parameters onto the flight model's (ArduPilot units)."""
        p, q = self.px4, v.params
        self._horizontal_limits(v)
        q.set("WPNAV_SPEED_UP", p["MPC_Z_VEL_MAX_UP"] * 100)
        q.set("WPNAV_SPEED_DN", p["MPC_Z_VEL_MAX_DN"] * 100)
        q.set("LAND_SPEED", p["MPC_LAND_SPEED"] * 100)
        q.set("LAND_ALT_LOW", p["MPC_LAND_ALT2"] * 100)
        q.set("RTL_ALT", p["RTL_RETURN_ALT"] * 100)
        q.set("DISARM_DELAY", max(p["COM_DISARM_PRFLT"], 0))
        q.set("SIM_TANK_L", p["SIM_TANK_L"])
        q.set("SIM_PUMP_LPS", p["SIM_PUMP_LPS"])
        if not v.armed:
            v.tank.fill(q["SIM_TANK_L"])

    def _horizontal_limits(self, v: VehicleView) -> None:
        """The flight model's horizontal speed and acceleration: OFFBOARD's position loop flies
        to MPC_XY_VEL_MAX at MPC_ACC_HOR_MAX (PX4 SITL: a 20 m position-only step within 1 m in
        3.97 s), the other modes MPC_XY_CRUISE at MPC_ACC_HOR."""
        p, q = self.px4, v.params
        offboard = self.mode == (OFFBOARD, 0)
        q.set("WPNAV_SPEED", p["MPC_XY_VEL_MAX" if offboard else "MPC_XY_CRUISE"] * 100)
        q.set("WPNAV_ACCEL", min(p["MPC_ACC_HOR_MAX" if offboard else "MPC_ACC_HOR"] * 100, 500))

    def _value(self, name: str) -> object:
        spec = self.px4.specs[name]
        return M.MAVLink_param_value_message(
            name.encode("ascii"),
            _bytewise(self.px4[name], spec.type),
            spec.type,
            len(self.px4),
            self.px4.index(name),
        )

    def param_count(self, v: VehicleView) -> int:
        return len(self.px4)

    def param_values(self, v: VehicleView, start: int, stop: int) -> list[MavMessage]:
        return [self._value(n) for n in self.px4.names[start:stop]]

    def param_read(self, v: VehicleView, msg: MavMessage, ch: Channel) -> None:
        if msg.param_index >= 0:
            if msg.param_index < len(self.px4):
                ch.send(self._value(self.px4.names[msg.param_index]))
            return
        name = msg.param_id if isinstance(msg.param_id, str) else msg.param_id.decode()
        name = name.split("\x00", 1)[0]
        if name in self.px4:
            ch.send(self._value(name))

    def param_set(self, v: VehicleView, msg: MavMessage, ch: Channel) -> None:
        name = param_name(msg.param_id)
        spec = self.px4.specs.get(name)
        if spec is None:
            v.stats.ignored["param_set:" + name] += 1
            return
        value = _from_bytewise(msg.param_value, spec.type if msg.param_type == INT32 else REAL32)
        if self.px4.set(name, value) is None:
            return
        self._sync_params(v)
        v.broadcast(self._value(name))

    def gcs_heartbeat(self, v: VehicleView, msg: MavMessage) -> None:
        """GCS heartbeats are only recorded (PX4 has no MAV_GCS_SYSID)."""
        if msg.type == M.MAV_TYPE_GCS:
            v.last_gcs_hb = v.t

    def attach(self, v: VehicleView, ch: Channel) -> None:
        for mid, interval in DEFAULT_STREAMS.items():
            ch.scheduler.default(mid, interval, v.t)

    # ------------------------------------------------------------------ modes
    def custom_mode(self, v: VehicleView) -> int:
        main, sub = self.mode
        return (main << 16) | (sub << 24)

    def set_px4_mode(
        self, v: VehicleView, main: int, sub: int = 0, reason: str = "", user: bool = False
    ) -> bool:
        """Change to PX4 mode (main, sub), False (with a text) when refused; ``user``: asked for
        by a client (DO_SET_MODE / SET_MODE), which sets the mode PX4 returns to."""
        key = (main, sub if main == PX4_AUTO else 0)
        behaviour = BEHAVIOUR.get(key)
        if behaviour is None:
            return False
        if main == OFFBOARD and key != self.mode and not self._setpoints_streaming(v.t):
            v.text(M.MAV_SEVERITY_CRITICAL, "Switching to Offboard rejected: no setpoints")
            return False
        if behaviour in (AUTO, LOITER, RTL) and not v.ekf_ready:
            v.text(M.MAV_SEVERITY_CRITICAL, "Mode switch rejected: no position estimate")
            return False
        if behaviour == AUTO and not v.auto.has_mission():
            v.text(M.MAV_SEVERITY_CRITICAL, "Mode switch rejected: no mission")
            return False
        if reason != "offboard lost":
            self.offboard_failsafe = False  # any other mode change ends the failsafe
        if user:
            self.intent = key
            if key not in PREVENTS_ARMING and key != (PX4_AUTO, TAKEOFF):
                self.after_disarm = key
        self._enter(v, key, reason)
        return True

    def _enter(self, v: VehicleView, key: tuple[int, int], reason: str) -> None:
        """Fly PX4 mode ``key`` from now (no checks)."""
        prev = self.mode
        if key == prev:
            return
        self.mode = key
        self._horizontal_limits(v)
        behaviour = BEHAVIOUR[key]
        if behaviour != v.mode:
            v.enter_mode(behaviour, reason)
        v.event(f"px4 mode {prev}->{key} {reason}".strip())

    def set_mode(self, v: VehicleView, mode: Mode, reason: str = "") -> bool:
        """Internal (ArduCopter-numbered) requests from failsafes map onto PX4 modes."""
        target = FOR_BEHAVIOUR.get(mode)
        if target is None:
            return super().set_mode(v, mode, reason)
        return self.set_px4_mode(v, *target, reason=reason)

    def set_mode_message(self, v: VehicleView, msg: MavMessage, ch: Channel) -> None:
        """PX4 turns SET_MODE into a DO_SET_MODE vehicle command and acks that (command 176)."""
        ok = False
        if msg.base_mode & M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            cm = msg.custom_mode
            ok = self.set_px4_mode(v, (cm >> 16) & 0xFF, (cm >> 24) & 0xFF, user=True)
        ch.send(
            M.MAVLink_command_ack_message(
                M.MAV_CMD_DO_SET_MODE,
                ACCEPTED if ok else TEMP_REJECTED,
                0,
                0,
                msg.get_srcSystem(),
                msg.get_srcComponent(),
            )
        )

    def do_set_mode(self, v: VehicleView, p: Params) -> int:
        if not _i(p[0]) & M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            return FAILED
        return ACCEPTED if self.set_px4_mode(v, _i(p[1]), _i(p[2]), user=True) else TEMP_REJECTED

    # ------------------------------------------------------------------ arming, takeoff
    def prearm_failure(self, v: VehicleView) -> str:
        if v.t - v.t_boot < min(2.0, v.cfg.boot_s):
            return "Preflight Fail: sensors not ready"
        if self.mode not in ARMABLE or self.mode in PREVENTS_ARMING:
            return ARMING_DENIED  # "Mode not suitable for arming" in PX4's health report
        if self.mode == (OFFBOARD, 0) and not self._setpoints_streaming(v.t):
            return ARMING_DENIED  # "No offboard signal" in PX4's health report
        if not v.ekf_ready:
            return "Preflight Fail: no valid position estimate"
        return ""

    def disarmed(self, v: VehicleView, why: str) -> None:
        """PX4 returns to the last mode asked for that allows arming (OFFBOARD after a LAND
        commanded from OFFBOARD: PX4 SITL) and says how it disarmed."""
        how = {"landed": "landing", "auto": "auto preflight disarming"}.get(why, "external command")
        v.text(M.MAV_SEVERITY_INFO, f"Disarmed by {how}")
        self.offboard_failsafe = False
        self._enter(v, self.after_disarm, "disarmed")

    def land_disarm_s(self, v: VehicleView) -> float:
        """Touchdown to disarm in LAND/RTL: the land detector, then COM_DISARM_LAND (PX4 SITL:
        "Landing detected" to "Disarmed by landing" 2.0 s at its default 2)."""
        return LAND_DETECT_S + max(float(self.px4["COM_DISARM_LAND"]), 0.0)

    def takeoff(self, v: VehicleView, p: Params) -> int:
        """PX4: NAV_TAKEOFF param7 is AMSL; NaN means MIS_TAKEOFF_ALT above home. No spool-up
        wait; HOLD when the altitude is reached (``timers``)."""
        if not v.armed or not v.landed or not v.ekf_ready:
            return FAILED
        alt = p[6]
        rel = alt - v.home.alt_m if math.isfinite(alt) else self.px4["MIS_TAKEOFF_ALT"]
        if rel <= 0:
            rel = self.px4["MIS_TAKEOFF_ALT"]
        if not self.set_px4_mode(v, PX4_AUTO, TAKEOFF):
            return FAILED
        v.nav.takeoff(v.body.position, rel, v.t, spool_s=0.0)
        v.landed = False
        v.event(f"takeoff {rel:.1f}")
        return ACCEPTED

    # ------------------------------------------------------------------ offboard
    def accepts_setpoints(self, v: VehicleView) -> bool:
        return self.mode == (OFFBOARD, 0)

    def setpoint_received(self, v: VehicleView) -> None:
        self.setpoint_times.append(v.t)
        self.last_setpoint_t = v.t

    def _setpoints_streaming(self, t: float) -> bool:
        """Setpoints arrive faster than OFFBOARD_MIN_HZ: the last one is fresher than 1/2 s and
        came less than 1/2 s after the one before. A single fresh setpoint counts as a stream
        starting: PX4's commander only checks that offboard_control_mode is fresh, and MAVSDK's
        documented set-then-start sequence sends exactly one before OFFBOARD is requested (a
        two-setpoint rule makes MAVSDK's Offboard.start() fail with COMMAND_DENIED)."""
        ts = self.setpoint_times
        period = 1.0 / OFFBOARD_MIN_HZ
        if not ts or t - ts[-1] >= period:
            return False
        return len(ts) < 2 or ts[-1] - ts[-2] < period

    def timers(self, v: VehicleView) -> None:
        climb_to = v.nav.climb_to
        if self.mode == (PX4_AUTO, TAKEOFF) and climb_to is not None and v.alt >= climb_to - 0.3:
            v.nav.takeoff_done()
            self.set_px4_mode(v, PX4_AUTO, HOLD, "takeoff complete")
        if (
            v.armed
            and self.mode == (OFFBOARD, 0)
            and self.last_setpoint_t is not None
            and v.t - self.last_setpoint_t > self.px4["COM_OF_LOSS_T"]
        ):
            v.text(M.MAV_SEVERITY_CRITICAL, "Failsafe activated")
            self.offboard_failsafe = True
            target = OFFBOARD_LOSS_MODE.get(int(self.px4["COM_OBL_RC_ACT"]), (PX4_AUTO, RETURN))
            if v.landed or not self.set_px4_mode(v, *target, reason="offboard lost"):
                self.set_px4_mode(v, PX4_AUTO, PX4_LAND, "offboard lost")
        elif self.offboard_failsafe and v.armed and self._setpoints_streaming(v.t):
            self.offboard_failsafe = False  # the failsafe clears with its cause: OFFBOARD again
            if self.intent == (OFFBOARD, 0):
                self._enter(v, (OFFBOARD, 0), "offboard regained")


def do_set_actuator(v: Vehicle, p: Params, frame: int | None, ch: Channel) -> int:
    """DO_SET_ACTUATOR p1 (-1..1, NaN = unchanged) drives the pump output."""
    value = p[0]
    if math.isfinite(value):
        v.outputs.set_fraction(v.outputs.pump, (max(-1.0, min(1.0, value)) + 1.0) / 2.0)
    return ACCEPTED


class Px4Vehicle(Vehicle):
    """A Vehicle with the PX4 flavour (it overrides nothing; the PX4 state is readable here)."""

    def __init__(self, cfg: VehicleConfig, t0: float = 0.0) -> None:
        super().__init__(cfg, t0, flavour=Px4(cfg.system_id))

    px4_mode = property(lambda s: s.flavour.mode)
    px4 = property(lambda s: s.flavour.px4)
    setpoint_times = property(lambda s: s.flavour.setpoint_times)
    last_setpoint_t = property(lambda s: s.flavour.last_setpoint_t)
