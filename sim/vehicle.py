"""One emulated ArduCopter: mode/arming state machine, point-mass flight, sprayer, failsafes.

The vehicle never touches sockets or wall time. The emulator feeds it decoded messages with
``handle(msg, channel)`` and advances it with ``update(t)`` (simulated seconds); it replies by
``channel.send(msg)`` and broadcasts through every attached channel. Behaviour follows ArduCopter
4.x as observed in SITL (../shared/DESIGN.md sections 4 and 4a).
"""

from __future__ import annotations

import math
from collections import Counter
from dataclasses import dataclass, field

from cropduster.geo import GeoOrigin, degE7
from sim.auto import AutoMixin
from sim.commands import (  # noqa: F401  (re-exported names, from before the split)
    FORCE_ARM_MAGIC,
    FORCE_DISARM_MAGIC,
    MIN_STREAM_INTERVAL_S,
    CommandsMixin,
)
from sim.consts import (  # noqa: F401  (re-exported: px4.py and older imports use them here)
    ACCEPTED,
    ALT_HOLD,
    ARMABLE,
    AUTO,
    BRAKE,
    DENIED,
    FAILED,
    GUIDED,
    LAND,
    LOITER,
    MODE_NAMES,
    NEEDS_POSITION,
    RTL,
    STABILIZE,
    TEMP_REJECTED,
    UNSUPPORTED,
    M,
)
from sim.counters import BoundedCounter
from sim.failsafe import FailsafeMixin
from sim.fence import FENCE_GIVE_UP_M, FenceMixin  # noqa: F401
from sim.guided import POS_IGNORE, VEL_IGNORE, GuidedMixin  # noqa: F401
from sim.mission_proto import FENCE, MISSION, Item, MissionTransfers
from sim.params import ParamTable, ardupilot_specs
from sim.physics import (  # noqa: F401
    GUIDED_VEL_TIMEOUT_S,
    KP,
    MAX_DT,
    PHYSICS_DT,
    VERT_ACC,
    PhysicsMixin,
)
from sim.sprayer import SprayerMixin
from sim.telemetry import (  # noqa: F401
    DATA_STREAMS,
    EKF_READY_FLAGS,
    PARAMS_PER_TICK,
    STREAMABLE,
    TelemetryMixin,
)


class Channel:
    """One client connection as the vehicle sees it: a send function and its own stream table."""

    def __init__(self) -> None:
        self.streams: dict[int, list[float]] = {}  # msg id -> [interval_s, next_due_t]
        self.transfers: MissionTransfers | None = None
        self.param_cursor: int | None = None  # next PARAM_VALUE index of a list request

    def send(self, msg: object) -> None:  # pragma: no cover - replaced by transports
        raise NotImplementedError


@dataclass(frozen=True)
class VehicleConfig:
    """Identity and start state of one vehicle: system id, home (EKF origin), boot period."""

    system_id: int
    home: GeoOrigin
    boot_s: float = 41.0
    heading_deg: float = 0.0
    params: tuple[tuple[str, float], ...] = ()  # applied at boot, as SITL's --defaults

    def __post_init__(self) -> None:
        if not (isinstance(self.system_id, int) and 1 <= self.system_id <= 254):
            raise ValueError(f"system_id = {self.system_id!r}: must be an integer in 1..254")
        if not (math.isfinite(self.boot_s) and self.boot_s >= 0):
            raise ValueError(f"boot_s = {self.boot_s!r}: must be finite and >= 0")


@dataclass
class Stats:
    """What the vehicle ignored or refused, by reason (tests and logs read these)."""

    ignored: BoundedCounter = field(default_factory=BoundedCounter)  # keys carry client input
    handled: Counter = field(default_factory=Counter)
    errors: Counter = field(default_factory=Counter)  # exceptions caught, by where and type


class Vehicle(CommandsMixin, GuidedMixin, AutoMixin, PhysicsMixin, SprayerMixin, TelemetryMixin,
              FenceMixin, FailsafeMixin):
    """An ArduCopter-like autopilot. Positions are NED metres from home; time is simulated s."""

    autopilot_type = M.MAV_AUTOPILOT_ARDUPILOTMEGA
    vehicle_type = M.MAV_TYPE_QUADROTOR

    def __init__(self, cfg: VehicleConfig, t0: float = 0.0) -> None:
        self.cfg = cfg
        self.sysid = cfg.system_id
        self.origin = cfg.home  # the EKF origin: LOCAL_NED (0, 0, 0); never moves
        self.home = cfg.home  # RTL target, HOME_POSITION, relative altitudes; DO_SET_HOME moves it
        self.home_ned = (0.0, 0.0, 0.0)  # home in the origin's NED frame
        self.params = ParamTable(self._param_specs())
        self._apply_params(cfg.params)
        self.channels: list[Channel] = []
        self.stats = Stats()
        self.t = t0
        self.t_boot = t0
        # kinematic state (NED, m and m/s)
        self.n = self.e = self.d = 0.0
        self.vn = self.ve = self.vd = 0.0
        self.an = self.ae = self.ad = 0.0  # acceleration (the controller's jerk limit)
        self.yaw = math.radians(cfg.heading_deg)
        self.yaw_target: float | None = None  # an explicit yaw from a setpoint
        self.yaw_track: float | None = None  # bearing to the position target (face travel)
        self.liftoff_t = t0  # when a takeoff's spool-up ends
        self.rtl_loiter_until = t0
        # autopilot state
        self.mode = STABILIZE
        self.armed = False
        self.arm_t = 0.0
        self.landed = True
        self.ground_since = t0
        self.climb_to: float | None = None  # takeoff target altitude (m, up)
        self.tgt: tuple[float, float, float] = (0.0, 0.0, 0.0)  # position target NED
        self.tgt_vel: tuple[float, float, float] | None = None
        self.tgt_ff: tuple[float, float, float] | None = None  # velocity feed-forward (pos+vel)
        self.tgt_vel_t = 0.0
        self.guided_early = False  # GUIDED entered before the EKF was ready (SITL quirk)
        self.speed_override: float | None = None
        self.rtl_stage = ""
        self.ekf_ready = False
        self.home_sent = False
        self.ever_attached = False
        self.next_unsolicited = t0
        self.unsolicited_k = 0
        self.last_gcs_hb: float | None = None
        self.gcs_failsafe = False
        self.batt_failsafe = False
        self.fence_breached = False
        self.consumed_mah = 0.0
        # sprayer and outputs
        self._refresh_outputs()
        self.servo = [0] * 17  # index 1..16 (PWM us)
        for ch in range(1, 17):
            self.servo[ch] = self._ranges[ch][0] if self._function(ch) else 0
        self.sprayer_active = False
        self.spraying = False
        self.spray_speed_t: float | None = None
        self.tank_l = self.params.used["SIM_TANK_L"] if "SIM_TANK_L" in self.params \
            else 0.0
        self.sprayed_l = 0.0
        self.spray_fraction = 0.0
        self.pump_servo = 9  # the output whose PWM is the pump (the world sets the mission's)
        # missions
        self.store: dict[int, list[Item]] = {MISSION: [], FENCE: [], 2: []}
        self.fence_polys: list[list[tuple[float, float]]] = []
        self.mission_seq = 0
        self.auto_item: Item | None = None
        self.auto_hold_until: float | None = None
        self.auto_running = False
        self.statustexts: list[tuple[float, int, str]] = []
        self.events: list[tuple[float, str]] = []

    # ------------------------------------------------------------------ set-up hooks
    def _param_specs(self):
        return ardupilot_specs(self.sysid)

    def _apply_params(self, values) -> None:
        """Boot-time values (a .parm file): stored as PARAM_SET stores them; a name this
        autopilot does not have is a ValueError naming it."""
        for name, value in values:
            if self.params.set(name, value, clamp=False) is None:
                raise ValueError(f"--params: {name} = {value!r}: no such parameter on "
                                 f"{type(self).__name__}")

    def attach(self, ch: Channel) -> None:
        if not self.ever_attached:  # SITL boots when its first client connects
            self.ever_attached = True
            self.t_boot = self.ground_since = self.next_unsolicited = self.t
            self.ekf_ready = self.home_sent = False
            self.unsolicited_k = 0
        ch.transfers = MissionTransfers(self.store, self._on_stored, self._home_item)
        self.channels.append(ch)

    def detach(self, ch: Channel) -> None:
        if ch in self.channels:
            self.channels.remove(ch)

    # ------------------------------------------------------------------ helpers
    @property
    def alt(self) -> float:
        return -self.d

    @property
    def ground_speed(self) -> float:
        return math.hypot(self.vn, self.ve)

    def _boot_ms(self) -> int:
        return int((self.t - self.t_boot) * 1000) & 0xFFFFFFFF

    def broadcast(self, msg: object) -> None:
        for ch in list(self.channels):
            ch.send(msg)

    def text(self, severity: int, s: str) -> None:
        """STATUSTEXT to every client (and kept for tests/logs)."""
        self.statustexts.append((self.t, severity, s))
        self.broadcast(M.MAVLink_statustext_message(severity, s[:50].encode("ascii")))

    def event(self, s: str) -> None:
        self.events.append((self.t, s))

    def _where(self) -> str:
        """'n,e,alt' in metres, for events that tests and logs check after the fact."""
        return f"{self.n:.2f},{self.e:.2f},{self.alt:.2f}"

    def geodetic(self) -> tuple[float, float, float]:
        """(lat_deg, lon_deg, alt_m AMSL) of the vehicle."""
        return self.origin.to_geodetic(self.e, self.n, self.alt)

    def ned_of(self, lat: float, lon: float, alt_rel: float) -> tuple[float, float, float]:
        """NED (origin frame) of a point given with its altitude above home."""
        e, n, _u = self.origin.to_enu(lat, lon, self.origin.alt_m)
        return n, e, self.home_ned[2] - alt_rel

    @property
    def alt_above_home(self) -> float:
        return self.home_ned[2] - self.d

    def _home_item(self) -> Item:
        return Item(0, 0, 0, M.MAV_FRAME_GLOBAL, M.MAV_CMD_NAV_WAYPOINT, 0, 1, 0, 0, 0, 0,
                    degE7(self.home.lat_deg), degE7(self.home.lon_deg), self.home.alt_m, MISSION)

    # ------------------------------------------------------------------ inbound
    def handle(self, msg: object, ch: Channel) -> None:
        """Obey one decoded message from a client (ignoring, and counting, what is not for us)."""
        kind = msg.get_type()
        ts = getattr(msg, "target_system", None)
        if ts is not None and ts not in (0, self.sysid):
            self.stats.ignored["other_system"] += 1
            return
        tc = getattr(msg, "target_component", None)
        if tc is not None and tc not in (0, 1):
            self.stats.ignored["other_component"] += 1
            return
        name = self._handlers.get(kind)
        if name is None:
            if ch.transfers is not None and kind.startswith("MISSION_") and ch.transfers.handle(
                    msg, ch.send, self.t):
                self.stats.handled[kind] += 1
                return
            self.stats.ignored["unhandled:" + kind] += 1
            return
        self.stats.handled[kind] += 1
        getattr(self, name)(msg, ch)  # by name: a subclass override is always the one called

    def _h_heartbeat(self, msg, ch) -> None:
        if msg.get_srcSystem() == int(self.params[self._mygcs_param]):
            self.last_gcs_hb = self.t  # any type: ArduPilot only looks at the system id
            if self.gcs_failsafe:
                self.gcs_failsafe = False
                self.text(M.MAV_SEVERITY_INFO, "GCS Failsafe Cleared")

    _mygcs_param = "MAV_GCS_SYSID"  # SYSID_MYGCS before ArduCopter 4.7

    def _h_set_mode(self, msg, ch) -> None:
        """SET_MODE (the message): ArduCopter 4.7 changes mode and sends no COMMAND_ACK (only
        MAV_CMD_DO_SET_MODE is acked); the client sees the change in the HEARTBEAT that
        set_mode sends at once."""
        if msg.base_mode & M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            self.set_mode(msg.custom_mode)

    def _h_param_request_list(self, msg, ch) -> None:
        """Start (or restart: repeated requests coalesce) this client's parameter list; it is
        sent PARAMS_PER_TICK at a time by emit(), so one small packet cannot stall the loop."""
        ch.param_cursor = 0

    def _param_list_values(self, start: int, stop: int) -> list:
        names = self.params.names
        return [self.params.param_value(n) for n in names[start:stop]]

    def _param_count(self) -> int:
        return len(self.params)

    def _h_param_request_read(self, msg, ch) -> None:
        if msg.param_index >= 0:  # by index; -1 means by name
            if msg.param_index < len(self.params):
                ch.send(self.params.param_value(self.params.names[msg.param_index]))
            return
        name = _param_name(msg.param_id)
        if name in self.params:
            ch.send(self.params.param_value(name))
        else:
            self.stats.ignored["param_read:" + name] += 1

    def _h_param_set(self, msg, ch) -> None:
        name = _param_name(msg.param_id)
        if self.params.set(name, msg.param_value, clamp=False) is None:  # stored as sent
            self.stats.ignored["param_set:" + name] += 1
            return  # ArduPilot stays silent on unknown names
        self._param_changed(name)
        self.broadcast(self.params.param_value(name))

    def _param_changed(self, name: str) -> None:
        if name.startswith("SERVO"):
            self._refresh_outputs()
        if name == "SIM_TANK_L" and not self.armed:
            self.tank_l = self.params.used[name]

    def _h_request_data_stream(self, msg, ch) -> None:
        ids = DATA_STREAMS.get(msg.req_stream_id, ())
        for mid in ids:
            if msg.start_stop and msg.req_message_rate > 0:
                ch.streams[mid] = [max(1.0 / msg.req_message_rate, MIN_STREAM_INTERVAL_S),
                                   self.t]
            else:
                ch.streams.pop(mid, None)

    def _h_timesync(self, msg, ch) -> None:
        """Answer a TIMESYNC request (tc1 = 0) with our clock in ns, as ArduPilot does."""
        if msg.tc1 == 0:
            ch.send(M.MAVLink_timesync_message(int(self.t * 1e9), msg.ts1))

    def _h_ping(self, msg, ch) -> None:
        """Answer a broadcast PING request by echoing it to the sender."""
        if msg.target_system == 0:
            ch.send(M.MAVLink_ping_message(msg.time_usec, msg.seq, msg.get_srcSystem(),
                                           msg.get_srcComponent()))

    _handlers: dict[str, str] = {}  # message type -> handler method name
    _after_ack = None
    _auto_waits_on_ground = True  # ArduCopter: AUTO entered landed starts on MISSION_START
    _ekf_ready_text = "EKF3 IMU0 is using GPS"

    # ------------------------------------------------------------------ commands
    def arm(self, force: bool = False) -> int:
        if self.armed:
            return ACCEPTED
        if not force:
            reason = self._prearm_failure()
            if reason:
                self.text(M.MAV_SEVERITY_CRITICAL, reason)
                return FAILED
        self.armed = True
        self.arm_t = self.t
        self.ground_since = self.t
        self.tgt = (self.n, self.e, self.d)
        self.event("armed")
        self.text(M.MAV_SEVERITY_INFO, "Arming motors")
        self._on_armed()
        return ACCEPTED

    def _on_armed(self) -> None:
        if self.mode == AUTO:
            self._auto_start()

    def _prearm_failure(self) -> str:
        """Why arming fails now ('' if it may): the checks ArduCopter runs on an arm command,
        reported with its "Arm: " prefix (SITL: every mode fails until the EKF is ready)."""
        if not self.home_known():
            return "Arm: AHRS: waiting for home"
        if not self.ekf_ready:
            return "Arm: Accels inconsistent"  # what SITL says between home and the EKF
        if self.mode not in ARMABLE:
            return "Arm: Mode not armable"
        if self.batt_failsafe:
            return "PreArm: Battery failsafe"
        if self._fence_enabled() and self._fence_breach_reason():
            return "PreArm: Vehicle breaching fence"
        return ""

    def disarm(self, force: bool = False, why: str = "") -> int:
        if not self.armed:
            return ACCEPTED
        if not self.landed and not force:
            self.text(M.MAV_SEVERITY_CRITICAL, "Disarm: not landed")
            return FAILED
        self.armed = False
        self.climb_to = None
        self.fence_breached = False
        self.auto_running = False
        self.event("disarmed:" + why)
        self.text(M.MAV_SEVERITY_INFO, "Disarming motors")
        return ACCEPTED

    _commands: dict[int, str] = {}  # MAV_CMD -> handler method name

    # ------------------------------------------------------------------ modes
    def set_mode(self, mode: int, reason: str = "") -> bool:
        """Change flight mode as ArduCopter would; False (plus STATUSTEXT) when refused."""
        if mode not in MODE_NAMES:
            self.text(M.MAV_SEVERITY_WARNING, f"Flight mode change failed: unknown mode {mode}")
            return False
        if mode in NEEDS_POSITION and not self.ekf_ready:
            self.text(M.MAV_SEVERITY_WARNING, f"Mode change to {MODE_NAMES[mode]} failed: "
                      "requires position")
            return False
        if mode == AUTO and len(self.store[MISSION]) <= 1:
            self.text(M.MAV_SEVERITY_WARNING, "Mode change to AUTO failed: no mission")
            return False
        if mode == self.mode:
            return True
        prev = self.mode
        self.mode = mode
        self.event(f"mode {MODE_NAMES.get(prev)}->{MODE_NAMES[mode]} {reason}".strip())
        self.tgt_vel = None
        self.tgt_ff = None
        self.yaw_target = self.yaw_track = None
        if prev == AUTO:
            self.auto_running = False
        self.speed_override = None
        if mode == GUIDED:
            self.guided_early = not self.ekf_ready
            self.tgt = (self.n, self.e, self.d)
            if self.climb_to is not None:
                self.tgt = (self.n, self.e, -self.climb_to)
        else:
            self.guided_early = False
            self.climb_to = None
        if mode in (LOITER, BRAKE, STABILIZE, ALT_HOLD):
            self.tgt = (self.n, self.e, self.d)
        if mode == LAND:
            self.tgt = (self.n, self.e, self.d)
        if mode in (RTL, LAND):
            self.rtl_stage = "climb" if mode == RTL else "land"
        if mode == AUTO and self.armed and not (self.landed and self._auto_waits_on_ground):
            self._auto_start()  # in the air; on the ground ArduCopter waits for MISSION_START
        self.broadcast(self.heartbeat())  # as Copter::set_mode: the new mode shows at once
        return True

    # ------------------------------------------------------------------ missions
    def _on_stored(self, mtype: int) -> None:
        if mtype == FENCE:
            self.fence_polys = self._parse_fence(self.store[FENCE])
            self.fence_breached = False
        if mtype == MISSION:
            self.mission_seq = 0
            if self.mode == AUTO:
                self.auto_running = False

    # ------------------------------------------------------------------ time
    def update(self, t: float) -> None:
        """Advance to simulated time ``t``: flight, timers, failsafes, sprayer, then streams."""
        behind = t - self.t
        # after a stall, coarser steps (<= 8 per call, at most MAX_DT) keep an overloaded
        # emulator from spiralling; the P loops stay stable for dt < 2 / KP
        step = min(max(PHYSICS_DT, behind / 8.0), MAX_DT)
        while self.t < t - 1e-9:  # timers per physics step: events keep their time in a stall
            dt = min(step, t - self.t)
            self.t += dt
            self._step(dt)
            self._timers()

    def _timers(self) -> None:
        if not self.ekf_ready and self.t - self.t_boot >= self.cfg.boot_s:
            self.ekf_ready = True
            self.text(M.MAV_SEVERITY_INFO, self._ekf_ready_text)
        if not self.home_sent and self.home_known():
            self.home_sent = True  # SITL: origin and home are set ~20 s into its 41 s boot
            self.broadcast(self.build(M.MAVLINK_MSG_ID_HOME_POSITION))
            self.broadcast(self.build(M.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN))
        if self.t >= self.next_unsolicited:
            self._unsolicited()
        # auto-disarm on the ground
        delay = self.params["DISARM_DELAY"] if "DISARM_DELAY" in self.params else 10
        if self.armed and self.landed and self.climb_to is None and delay > 0 and \
                self.t - max(self.arm_t, self.ground_since) >= delay:
            self.disarm(why="auto")
        self._failsafes()

    # sprayer, outputs, tank, interlock: sim/sprayer.py (SprayerMixin)

    # telemetry (HEARTBEAT, builders, stream scheduler): sim/telemetry.py (TelemetryMixin)



def _param_name(raw: bytes | str) -> str:
    if isinstance(raw, bytes):
        raw = raw.decode("ascii", errors="replace")
    return raw.split("\x00", 1)[0].strip()




Vehicle._handlers = {
    "HEARTBEAT": "_h_heartbeat",
    "SET_MODE": "_h_set_mode",
    "COMMAND_LONG": "_h_command_long",
    "COMMAND_INT": "_h_command_int",
    "PARAM_REQUEST_LIST": "_h_param_request_list",
    "PARAM_REQUEST_READ": "_h_param_request_read",
    "PARAM_SET": "_h_param_set",
    "REQUEST_DATA_STREAM": "_h_request_data_stream",
    "SET_POSITION_TARGET_LOCAL_NED": "_h_set_position_target_local_ned",
    "SET_POSITION_TARGET_GLOBAL_INT": "_h_set_position_target_global_int",
    "MISSION_SET_CURRENT": "_h_mission_set_current",
    "TIMESYNC": "_h_timesync",
    "PING": "_h_ping",
}
Vehicle._commands = {
    M.MAV_CMD_COMPONENT_ARM_DISARM: "_c_arm",
    M.MAV_CMD_NAV_TAKEOFF: "_c_takeoff",
    M.MAV_CMD_NAV_LAND: "_c_land",
    M.MAV_CMD_NAV_RETURN_TO_LAUNCH: "_c_rtl",
    M.MAV_CMD_DO_SET_MODE: "_c_do_set_mode",
    M.MAV_CMD_SET_MESSAGE_INTERVAL: "_c_set_message_interval",
    M.MAV_CMD_GET_MESSAGE_INTERVAL: "_c_get_message_interval",
    M.MAV_CMD_REQUEST_MESSAGE: "_c_request_message",
    M.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES: "_c_request_autopilot_version",
    M.MAV_CMD_GET_HOME_POSITION: "_c_get_home",
    M.MAV_CMD_DO_SET_SERVO: "_c_do_set_servo",
    M.MAV_CMD_DO_SPRAYER: "_c_do_sprayer",
    M.MAV_CMD_DO_CHANGE_SPEED: "_c_change_speed",
    M.MAV_CMD_MISSION_START: "_c_mission_start",
    M.MAV_CMD_DO_SET_MISSION_CURRENT: "_c_set_mission_current",
    M.MAV_CMD_DO_SET_HOME: "_c_set_home",
    M.MAV_CMD_DO_REPOSITION: "_c_reposition",
}
