"""One emulated copter: composes the autopilot's parts and keeps the glue between them — message
and command dispatch, modes, arming, the failsafe responses, the physics step's order.

The parts own their state: ``body`` (sim/physics.py), ``nav`` (sim/navigator.py, every target),
``outputs`` (sim/outputs.py), ``sprayer`` (sim/sprayer.py), ``tank`` (sim/tank.py), ``battery``
(sim/battery.py), ``fence`` (sim/fence.py), ``auto`` (sim/auto.py, the mission store and AUTO);
``flavour`` (sim/flavour.py, or PX4's in sim/px4.py) is what clients see of the autopilot.
The vehicle never touches sockets or wall time: the emulator feeds it decoded messages with
``handle(msg, channel)``, advances it with ``update(t)`` (simulated seconds) and sends what is
due with ``emit(channel)``. Behaviour follows ArduCopter 4.7 SITL (../shared/DESIGN.md 4, 4a).
"""

from __future__ import annotations

import math
from collections import Counter
from dataclasses import dataclass, field

from cropduster.geo import GeoOrigin, degE7
from cropduster_sim import guided, telemetry
from cropduster_sim.auto import LANDING_COMMANDS, Auto, new_store
from cropduster_sim.battery import Battery
from cropduster_sim.channel import Channel
from cropduster_sim.consts import (
    ACCEPTED,
    ALT_HOLD,
    AUTO,
    BRAKE,
    DENIED,
    FAILED,
    GUIDED,
    LAND,
    MODE_NAMES,
    RTL,
    STABILIZE,
    UNSUPPORTED,
    M,
    Mode,
)
from cropduster_sim.consts import as_int as _i
from cropduster_sim.counters import BoundedCounter
from cropduster_sim.fence import FENCE_GIVE_UP_M, Fence
from cropduster_sim.flavour import ArduPilot
from cropduster_sim.mission_proto import FENCE, MISSION, Item, MissionTransfers
from cropduster_sim.navigator import Navigator
from cropduster_sim.outputs import Outputs
from cropduster_sim.params import ParamTable, ardupilot_specs
from cropduster_sim.physics import MAX_DT, PHYSICS_DT, Body
from cropduster_sim.sprayer import Sprayer
from cropduster_sim.streams import DATA_STREAMS, STREAMABLE
from cropduster_sim.tank import Tank

FORCE_ARM_MAGIC, FORCE_DISARM_MAGIC = 2989, 21196  # ArduPilot's param2 values
LOCATION_ALT_MAX_M = 83000.0  # ArduPilot's Location.alt limit (AP_Common/Location.h)
LAND_DETECT_S = 2.7  # touchdown -> disarm in LAND/RTL (SITL: 2.7 s, the land detector)
LAND_PAUSE_S = 4.0  # a failsafe LAND waits this long before descending (LAND_WITH_DELAY_MS)
FALL_M_S = 10.0  # disarmed in the air: it falls
# failsafe actions (SmartRTL is not modelled: its "or" fallback is used; DO_LAND_START -> RTL)
FS_ACTION = {1: RTL, 2: RTL, 3: RTL, 4: LAND, 5: LAND, 6: RTL, 7: BRAKE}  # FS_GCS_ENABLE
BATT_ACTION = {1: LAND, 2: RTL, 3: RTL, 4: LAND, 6: RTL, 7: BRAKE}  # BATT_FS_LOW_ACT (5: off)
DRIFT_MODES = (STABILIZE, ALT_HOLD)  # no position hold: they drift with the wind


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


class Vehicle:
    """An ArduCopter-like autopilot. Positions are NED metres from the EKF origin; time is
    simulated seconds. Handler, command and builder tables name methods, so a subclass's
    ``_h_*`` / ``_c_*`` / ``_b_*`` override is the one dispatched."""

    vehicle_type = M.MAV_TYPE_QUADROTOR

    def __init__(self, cfg: VehicleConfig, t0: float = 0.0, flavour: ArduPilot | None = None
                 ) -> None:
        self.cfg = cfg
        self.sysid = cfg.system_id
        self.flavour = flavour if flavour is not None else ArduPilot()
        self.origin = cfg.home  # the EKF origin: LOCAL_NED (0, 0, 0); never moves
        self._geo_key: tuple[float, float, float] | None = None
        self._geo = (0.0, 0.0, 0.0)
        self.home = cfg.home  # RTL target, HOME_POSITION, relative altitudes; DO_SET_HOME moves it
        self.home_ned = (0.0, 0.0, 0.0)  # home in the origin's NED frame
        self.params = ParamTable(ardupilot_specs(self.sysid))
        self._apply_params(cfg.params)
        self.channels: list[Channel] = []
        self.stats = Stats()
        self.t = t0
        self.t_boot = t0
        # the parts
        self.body = Body(math.radians(cfg.heading_deg))
        self.nav = Navigator(t0)
        self.outputs = Outputs(self.params)
        self.sprayer = Sprayer(self.params.values)
        self.tank = Tank(self.params.used.get("SIM_TANK_L", 0.0))
        self.battery = Battery(self.params.values)
        self.fence = Fence(self.params, self.origin)
        self.store = new_store()
        self.auto = Auto(self.store, self.nav)
        self.unsolicited = telemetry.Unsolicited(t0)
        # autopilot state
        self.mode: Mode = self.flavour.initial_mode
        self.armed = False
        self.arm_t = 0.0
        self.landed = True
        self.ground_since = t0
        self.guided_early = False  # GUIDED entered before the EKF was ready (SITL quirk)
        self.ekf_ready = False
        self.home_sent = False
        self.ever_attached = False
        self.last_gcs_hb: float | None = None
        self.gcs_failsafe = False
        self.batt_failsafe = False
        self.fence_breached = False
        self.land_pause_until = 0.0  # a failsafe LAND holds its height until then
        self.spray_fraction = 0.0  # of full flow, from the pump output (the world reads it)
        self.statustexts: list[tuple[float, int, str]] = []
        self.events: list[tuple[float, str]] = []
        self._after_ack = None
        self._dispatch_tables()
        self.flavour.bind(self)

    def _dispatch_tables(self) -> None:
        """Bound handlers by message type, command and message id (overrides included)."""
        fl = self.flavour
        self._handle = {k: getattr(self, name) for k, name in self._handlers.items()
                        if k not in fl.ignored_messages}
        self._commands = {c: getattr(self, name) for c, name in COMMANDS.items()}
        for c, fn in fl.commands().items():
            if fn is None:
                self._commands.pop(c, None)
            else:
                self._commands[c] = lambda p, frame, ch, fn=fn: fn(self, p, frame, ch)
        self._builders = {mid: (getattr(self, name) if hasattr(self, name)
                                else lambda fn=fn: fn(self))
                          for mid, (name, fn) in telemetry.BUILDERS.items()}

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
            self.t_boot = self.ground_since = self.t
            self.unsolicited.reset(self.t)
            self.ekf_ready = self.home_sent = False
        ch.transfers = MissionTransfers(self.store, self._on_stored, self._home_item)
        self.channels.append(ch)
        self.flavour.attach(self, ch)

    def detach(self, ch: Channel) -> None:
        if ch in self.channels:
            self.channels.remove(ch)

    # ------------------------------------------------------------------ state, as read outside
    n = property(lambda s: s.body.n, lambda s, x: setattr(s.body, "n", x))
    e = property(lambda s: s.body.e, lambda s, x: setattr(s.body, "e", x))
    d = property(lambda s: s.body.d, lambda s, x: setattr(s.body, "d", x))
    vn = property(lambda s: s.body.vn, lambda s, x: setattr(s.body, "vn", x))
    ve = property(lambda s: s.body.ve, lambda s, x: setattr(s.body, "ve", x))
    vd = property(lambda s: s.body.vd, lambda s, x: setattr(s.body, "vd", x))
    an = property(lambda s: s.body.an, lambda s, x: setattr(s.body, "an", x))
    ae = property(lambda s: s.body.ae, lambda s, x: setattr(s.body, "ae", x))
    ad = property(lambda s: s.body.ad, lambda s, x: setattr(s.body, "ad", x))
    yaw = property(lambda s: s.body.yaw, lambda s, x: setattr(s.body, "yaw", x))
    tgt = property(lambda s: s.nav.tgt)
    tgt_vel = property(lambda s: s.nav.tgt_vel)
    climb_to = property(lambda s: s.nav.climb_to)
    rtl_stage = property(lambda s: s.nav.rtl_stage)
    servo = property(lambda s: s.outputs.pwm)
    _ranges = property(lambda s: s.outputs.ranges)
    pump_servo = property(lambda s: s.outputs.pump, lambda s, ch: setattr(s.outputs, "pump", ch))
    tank_l = property(lambda s: s.tank.level_l, lambda s, x: s.tank.fill(x))
    sprayed_l = property(lambda s: s.tank.sprayed_l)
    sprayer_active = property(lambda s: s.sprayer.active)
    auto_running = property(lambda s: s.auto.running)
    mission_seq = property(lambda s: s.auto.seq)
    consumed_mah = property(lambda s: s.battery.consumed_mah)

    @property
    def alt(self) -> float:
        return -self.body.d

    @property
    def ground_speed(self) -> float:
        return self.body.ground_speed

    @property
    def alt_above_home(self) -> float:
        return self.home_ned[2] - self.body.d

    def geodetic(self) -> tuple[float, float, float]:
        """(lat_deg, lon_deg, alt_m AMSL) of the vehicle (kept while it has not moved: the
        position messages of one tick, and of every client, share one conversion)."""
        b = self.body
        key = (b.n, b.e, b.d)
        if key != self._geo_key:
            self._geo_key = key
            self._geo = self.origin.to_geodetic(b.e, b.n, -b.d)
        return self._geo

    def ned_of(self, lat: float, lon: float, alt_rel: float) -> tuple[float, float, float]:
        """NED (origin frame) of a point given with its altitude above home."""
        e, n, _u = self.origin.to_enu(lat, lon, self.origin.alt_m)
        return n, e, self.home_ned[2] - alt_rel

    def item_ned(self, it: Item) -> tuple[float, float, float]:
        """NED of a mission item (0, 0: here; altitude 0: the present one)."""
        alt = it.z
        if it.frame in (M.MAV_FRAME_GLOBAL, M.MAV_FRAME_GLOBAL_INT):
            alt = it.z - self.home.alt_m
        if it.x == 0 and it.y == 0:
            b = self.body
            return b.n, b.e, self.home_ned[2] - alt if alt != 0 else b.d
        return self.ned_of(it.x / 1e7, it.y / 1e7, alt)

    def where(self) -> str:
        """'n,e,alt' in metres, for events that tests and logs check after the fact."""
        b = self.body
        return f"{b.n:.2f},{b.e:.2f},{-b.d:.2f}"

    def home_known(self) -> bool:
        return telemetry.home_known(self)

    def _home_item(self) -> Item:
        return Item(0, 0, 0, M.MAV_FRAME_GLOBAL, M.MAV_CMD_NAV_WAYPOINT, 0, 1, 0, 0, 0, 0,
                    degE7(self.home.lat_deg), degE7(self.home.lon_deg), self.home.alt_m, MISSION)

    # ------------------------------------------------------------------ outbound
    def broadcast(self, msg: object) -> None:
        for ch in list(self.channels):
            ch.send(msg)

    def text(self, severity: int, s: str) -> None:
        """STATUSTEXT to every client (and kept for tests/logs)."""
        self.statustexts.append((self.t, severity, s))
        self.broadcast(M.MAVLink_statustext_message(severity, s[:50].encode("ascii")))

    def event(self, s: str) -> None:
        self.events.append((self.t, s))

    def build(self, mid: int) -> object | None:
        """Message ``mid`` from the current state (None if we do not produce it now)."""
        fn = self._builders.get(mid)
        return None if fn is None else fn()

    def heartbeat(self) -> object:
        return self._builders[M.MAVLINK_MSG_ID_HEARTBEAT]()

    def emit(self, ch: Channel) -> None:
        """Send what is due on ``ch``: its streams and the next slice of a parameter list."""
        ch.scheduler.run(self.t, self.build, ch.send, self._param_values,
                         self.flavour.param_count(self), self._emit_error)

    def _param_values(self, start: int, stop: int) -> list:
        return self.flavour.param_values(self, start, stop)

    def _emit_error(self, mid: int, exc: Exception) -> None:
        self.stats.errors[f"emit:{mid}:{type(exc).__name__}"] += 1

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
        fn = self._handle.get(kind)
        if fn is None:
            if ch.transfers is not None and kind.startswith("MISSION_") and ch.transfers.handle(
                    msg, ch.send, self.t):
                self.stats.handled[kind] += 1
                return
            self.stats.ignored["unhandled:" + kind] += 1
            return
        self.stats.handled[kind] += 1
        fn(msg, ch)

    def _h_heartbeat(self, msg, ch) -> None:
        self.flavour.gcs_heartbeat(self, msg)

    def gcs_seen(self) -> None:
        """A heartbeat from the GCS: the GCS failsafe's clock restarts (and it clears)."""
        self.last_gcs_hb = self.t
        if self.gcs_failsafe:
            self.gcs_failsafe = False
            self.text(M.MAV_SEVERITY_INFO, "GCS Failsafe Cleared")

    def _h_set_mode(self, msg, ch) -> None:
        self.flavour.set_mode_message(self, msg, ch)

    def _h_param_request_list(self, msg, ch) -> None:
        """Sent PARAMS_PER_TICK at a time by emit(), so one small packet cannot stall the loop."""
        ch.scheduler.start_param_list()

    def _h_param_request_read(self, msg, ch) -> None:
        self.flavour.param_read(self, msg, ch)

    def _h_param_set(self, msg, ch) -> None:
        self.flavour.param_set(self, msg, ch)

    def param_changed(self, name: str) -> None:
        """A stored parameter changed (PARAM_SET): refresh what caches it."""
        if name.startswith("SERVO"):
            self.outputs.refresh()
        if name == "SIM_TANK_L" and not self.armed:
            self.tank.fill(self.params.used[name])

    _param_changed = param_changed

    def _refresh_outputs(self) -> None:
        self.outputs.refresh()

    def _h_request_data_stream(self, msg, ch) -> None:
        sched = ch.scheduler
        for mid in DATA_STREAMS.get(msg.req_stream_id, ()):
            if msg.start_stop and msg.req_message_rate > 0:
                sched.request(mid, 1.0 / msg.req_message_rate, self.t)
            else:
                sched.stop(mid)

    def _h_set_position_target_local_ned(self, msg, ch) -> None:
        self.flavour.setpoint_received(self)
        if not self.flavour.accepts_setpoints(self):
            self.stats.ignored["setpoint_not_guided"] += 1
            return
        b = self.body
        self._setpoint(guided.decode_local(msg, b.position, b.yaw))

    def _h_set_position_target_global_int(self, msg, ch) -> None:
        self.flavour.setpoint_received(self)
        if not self.flavour.accepts_setpoints(self):
            self.stats.ignored["setpoint_not_guided"] += 1
            return
        self._setpoint(guided.decode_global(msg, self.body.position, self.home.alt_m,
                                            self.ned_of))

    def _setpoint(self, sp: guided.Setpoint) -> None:
        """Apply a decoded GUIDED setpoint to the Navigator as ArduCopter 4.x does."""
        if sp.invalid:
            self._guided_stop(sp.invalid)
            return
        here = self.body.position
        nav = self.nav
        if sp.pos is not None:
            if self.fence.enabled() and not self.fence.allows(sp.pos):
                # AC_Fence::check_destination_within_fence: the target is dropped without a
                # word, the copter carries on with what it was doing
                self.stats.ignored["setpoint_outside_fence"] += 1
                return
            if nav.climb_to is not None and self.landed:
                # a position target before the copter has left the ground ends the takeoff: it
                # stays on the ground and DISARM_DELAY after arming it disarms (SITL, DESIGN 4a)
                nav.cancel_takeoff(here)
                self.event("takeoff cancelled by a setpoint")
                self.stats.ignored["setpoint_during_spool_up"] += 1
                return
            nav.go_to(sp.pos, here, self.t, ff=sp.vel, yaw=sp.yaw)
        else:
            nav.fly_velocity(sp.vel, self.t, yaw=sp.yaw)
        self.stats.handled["setpoint"] += 1

    def _guided_stop(self, why: str) -> None:
        """Invalid GUIDED input: brake and hold where the copter stops (counted)."""
        self.stats.ignored[why] += 1
        self.nav.stop(self.body.position, self.t)
        self.event("guided stop: " + why)

    def _h_mission_set_current(self, msg, ch) -> None:
        self.auto.set_current(self, msg.seq)

    def _h_timesync(self, msg, ch) -> None:
        """Answer a TIMESYNC request (tc1 = 0) with our clock in ns, as ArduPilot does."""
        if msg.tc1 == 0:
            ch.send(M.MAVLink_timesync_message(int(self.t * 1e9), msg.ts1))

    def _h_ping(self, msg, ch) -> None:
        """Answer a broadcast PING request by echoing it to the sender."""
        if msg.target_system == 0:
            ch.send(M.MAVLink_ping_message(msg.time_usec, msg.seq, msg.get_srcSystem(),
                                           msg.get_srcComponent()))

    # ------------------------------------------------------------------ commands
    def _h_command_long(self, msg, ch) -> None:
        p = (msg.param1, msg.param2, msg.param3, msg.param4, msg.param5, msg.param6, msg.param7)
        self._command(msg, msg.command, p, None, ch)

    def _h_command_int(self, msg, ch) -> None:
        p = (msg.param1, msg.param2, msg.param3, msg.param4, msg.x / 1e7, msg.y / 1e7, msg.z)
        self._command(msg, msg.command, p, msg.frame, ch)

    def _command(self, msg, cmd: int, p: tuple, frame: int | None, ch: Channel) -> None:
        """One COMMAND_ACK for every command: UNSUPPORTED for unknown ones, FAILED when a
        handler raises on bad parameters; a reply the command asked for goes after the ACK."""
        fn = self._commands.get(cmd)
        try:
            result = UNSUPPORTED if fn is None else fn(p, frame, ch)
        except (ValueError, OverflowError):
            result = FAILED
        if fn is None:
            self.stats.ignored[f"command:{cmd}"] += 1
        ch.send(M.MAVLink_command_ack_message(cmd, result, 0, 0, msg.get_srcSystem(),
                                              msg.get_srcComponent()))
        post = self._after_ack
        if post is not None:
            self._after_ack = None
            post()

    def _reply_after_ack(self, ch: Channel, msg: object) -> None:
        self._after_ack = lambda: ch.send(msg)

    def _c_arm(self, p, frame, ch) -> int:
        if p[0] >= 0.5:
            return self.arm(_i(p[1]) == FORCE_ARM_MAGIC)
        return self.disarm(_i(p[1]) == FORCE_DISARM_MAGIC, "command")

    def _c_takeoff(self, p, frame, ch) -> int:
        return self.flavour.takeoff(self, p)

    def _c_land(self, p, frame, ch) -> int:
        return ACCEPTED if self.set_mode(LAND) else FAILED

    def _c_rtl(self, p, frame, ch) -> int:
        return ACCEPTED if self.set_mode(RTL) else FAILED

    def _c_do_set_mode(self, p, frame, ch) -> int:
        return self.flavour.do_set_mode(self, p)

    def _c_set_message_interval(self, p, frame, ch) -> int:
        mid, us = _i(p[0]), p[1]
        if mid not in STREAMABLE:
            return FAILED
        if us < 0:
            ch.scheduler.stop(mid)
        else:  # 0: the message's default interval
            ch.scheduler.request(mid, STREAMABLE[mid] if us == 0 else us / 1e6, self.t)
        return ACCEPTED

    def _c_get_message_interval(self, p, frame, ch) -> int:
        mid = _i(p[0])
        s = ch.scheduler.interval(mid)
        ch.send(M.MAVLink_message_interval_message(mid, int(s * 1e6) if s is not None else -1))
        return ACCEPTED

    def _c_request_message(self, p, frame, ch) -> int:
        msg = self.build(_i(p[0]))
        if msg is None:
            return FAILED
        self._reply_after_ack(ch, msg)
        return ACCEPTED

    def _c_request_autopilot_version(self, p, frame, ch) -> int:
        self._reply_after_ack(ch, self.build(M.MAVLINK_MSG_ID_AUTOPILOT_VERSION))
        return ACCEPTED

    def _c_get_home(self, p, frame, ch) -> int:
        if not self.home_known():
            return FAILED
        self._reply_after_ack(ch, self.build(M.MAVLINK_MSG_ID_HOME_POSITION))
        return ACCEPTED

    def _c_change_speed(self, p, frame, ch) -> int:
        if p[1] > 0:
            self.nav.set_speed(float(p[1]))
            return ACCEPTED
        return FAILED if p[1] < -1.5 else ACCEPTED

    def _c_set_home(self, p, frame, ch) -> int:
        if p[0] >= 0.5:
            lat, lon, alt = self.geodetic()
        else:
            lat, lon, alt = p[4], p[5], p[6]
        if not (math.isfinite(lat) and math.isfinite(lon) and abs(lat) <= 90 and abs(lon) <= 180):
            return FAILED
        if not (math.isfinite(alt) and abs(alt) <= LOCATION_ALT_MAX_M):
            return DENIED  # as SITL: an altitude a Location cannot hold is refused, home unchanged
        # home moves; the EKF origin (LOCAL_NED's zero) and the vehicle's local position do not
        self.home = GeoOrigin(lat, lon, alt)
        e, n, u = self.origin.to_enu(lat, lon, alt)
        self.home_ned = (n, e, -u)
        self.fence.move_home(self.home_ned)
        self.home_sent = False
        return ACCEPTED

    def _c_reposition(self, p, frame, ch) -> int:
        if self.mode != GUIDED and not self.set_mode(GUIDED):
            return FAILED
        lat, lon, alt = p[4], p[5], p[6]
        if frame in (M.MAV_FRAME_GLOBAL, M.MAV_FRAME_GLOBAL_INT):
            alt = alt - self.home.alt_m
        if not (math.isfinite(lat) and math.isfinite(lon)):
            return FAILED
        self.nav.reposition(self.ned_of(lat, lon, alt if math.isfinite(alt) else self.alt))
        return ACCEPTED

    def _c_do_set_servo(self, p, frame, ch) -> int:
        chan, pwm = _i(p[0]), _i(p[1])
        if not 1 <= chan <= 16:
            return FAILED
        if not self.outputs.settable(chan):
            self.text(M.MAV_SEVERITY_INFO, f"ServoRelayEvent: Channel {chan} is already in use")
            return FAILED
        self.outputs.set(chan, pwm)
        return ACCEPTED

    def _c_do_sprayer(self, p, frame, ch) -> int:
        if not self.params["SPRAY_ENABLE"]:
            return FAILED
        self.set_sprayer(p[0] >= 0.5)
        return ACCEPTED

    def set_sprayer(self, on: bool) -> None:
        """DO_SPRAYER on/off: on only permits spraying (AC_Sprayer::run); off stops the pump."""
        self.sprayer.run(on)
        if not on:
            self.outputs.sprayer(None)

    def _c_mission_start(self, p, frame, ch) -> int:
        if self.mode != AUTO or not self.armed:
            return FAILED
        self.auto.start(self, restart=True)
        return ACCEPTED

    def _c_set_mission_current(self, p, frame, ch) -> int:
        return ACCEPTED if self.auto.set_current(self, _i(p[0])) else FAILED

    # ------------------------------------------------------------------ AUTO's host
    def do_item(self, it: Item) -> bool:
        """A mission DO item: DO_SET_SERVO, DO_SPRAYER, DO_CHANGE_SPEED (others counted)."""
        cmd = it.command
        if cmd == M.MAV_CMD_DO_SET_SERVO:
            self._c_do_set_servo((it.param1, it.param2, 0, 0, 0, 0, 0), None, None)
        elif cmd == M.MAV_CMD_DO_SPRAYER:
            self.set_sprayer(it.param1 >= 0.5)
        elif cmd == M.MAV_CMD_DO_CHANGE_SPEED:
            if it.param2 > 0:
                self.nav.set_speed(float(it.param2))
        else:
            self.stats.ignored[f"mission_cmd:{cmd}"] += 1
            return False
        return True

    def waypoint_radius_m(self) -> float:
        return self.params.used["WPNAV_RADIUS"] / 100

    def mission_landed(self) -> None:
        self.disarm(why="mission landed")

    def _on_stored(self, mtype: int) -> None:
        if mtype == FENCE:
            self.fence.load(self.store[FENCE])
            self.fence_breached = False
        if mtype == MISSION:
            self.auto.stored()

    # ------------------------------------------------------------------ arming
    def prearm_failure(self) -> str:
        return self.flavour.prearm_failure(self)

    def arm(self, force: bool = False) -> int:
        if self.armed:
            return ACCEPTED
        if not force:
            reason = self.prearm_failure()
            if reason:
                self.text(M.MAV_SEVERITY_CRITICAL, reason)
                return FAILED
        self.armed = True
        self.arm_t = self.t
        self.ground_since = self.t
        self.nav.hold(self.body.position)
        self.event("armed")
        self.text(M.MAV_SEVERITY_INFO, "Arming motors")
        if self.mode == AUTO:
            self.auto.start(self)
        return ACCEPTED

    def disarm(self, force: bool = False, why: str = "") -> int:
        if not self.armed:
            return ACCEPTED
        if not self.landed and not force:
            self.text(M.MAV_SEVERITY_CRITICAL, "Disarm: not landed")
            return FAILED
        self.armed = False
        self.nav.takeoff_done()
        self.fence_breached = False
        self.auto.stop()
        self.event("disarmed:" + why)
        self.text(M.MAV_SEVERITY_INFO, "Disarming motors")
        return ACCEPTED

    # ------------------------------------------------------------------ modes
    def set_mode(self, mode: Mode, reason: str = "") -> bool:
        """Change flight mode (ArduCopter numbering; the flavour maps and checks it); False
        (plus STATUSTEXT) when refused."""
        return self.flavour.set_mode(self, mode, reason)

    def enter_mode(self, mode: Mode, reason: str = "") -> None:
        """Fly ``mode`` from now (the checks are the flavour's): the Navigator's targets for it,
        AUTO started in the air, and a HEARTBEAT at once (as Copter::set_mode)."""
        prev = self.mode
        self.mode = mode
        self.event(f"mode {_mode_name(prev)}->{_mode_name(mode)} {reason}".strip())
        if prev == AUTO:
            self.auto.stop()
        self.guided_early = mode == GUIDED and not self.ekf_ready
        self.land_pause_until = 0.0
        self.nav.enter_mode(mode, self.body.position, self.body.ground_speed)
        if mode == AUTO and self.armed and not (self.landed and self.flavour.auto_waits_on_ground):
            self.auto.start(self)  # in the air; on the ground ArduCopter waits for MISSION_START
        self.broadcast(self.heartbeat())

    # ------------------------------------------------------------------ time
    def update(self, t: float) -> None:
        """Advance to simulated time ``t``: flight, timers, failsafes, sprayer."""
        behind = t - self.t
        # after a stall, coarser steps (<= 8 per call, at most MAX_DT) keep an overloaded
        # emulator from spiralling; the P loops stay stable for dt < 2 / KP
        step = min(max(PHYSICS_DT, behind / 8.0), MAX_DT)
        while self.t < t - 1e-9:  # timers per physics step: events keep their time in a stall
            dt = min(step, t - self.t)
            self.t += dt
            self._step(dt)
            self._timers()

    def _step(self, dt: float) -> None:
        """One physics step: AUTO's progress, the Navigator's wanted velocity, the airframe,
        touchdown and the land detector, heading, then battery and sprayer."""
        u = self.params.used  # the values as used (stored as sent, constrained: AT_USE)
        mode, nav, b, auto = self.mode, self.nav, self.body, self.auto
        if mode == GUIDED:
            nav.guided_timeout(self.t, u["GUID_TIMEOUT"])
        elif mode == AUTO:
            auto.step(self)
        auto_landing = mode == AUTO and auto.flying(*LANDING_COMMANDS)
        landing = (mode == LAND and self.t >= self.land_pause_until) or (
            nav.rtl_stage == "land" and (mode == RTL or auto_landing))
        if self.landed and self.armed and nav.climb_to is not None and self.t >= nav.liftoff_t:
            self.landed = False  # motors spooled up: the takeoff climb begins
        if self.landed or not self.armed:
            if self.armed or self.landed:  # on the ground
                b.stop()
                if self.landed:
                    b.d = max(b.d, 0.0)
                if self.armed and mode in (LAND, RTL) and \
                        self.t - self.ground_since >= LAND_DETECT_S:
                    self.event("landed")
                    self.disarm(why="landed")
                self._consume(dt)
                return
            want = (0.0, 0.0, FALL_M_S)  # forced disarm in the air: it falls
            b.vd = FALL_M_S
        else:
            if mode == RTL or auto_landing:
                nav.rtl_step(b, self.home_ned, u["RTL_ALT"] / 100,
                             max(self.params.values["RTL_LOIT_TIME"], 0) / 1e3,
                             b.ground_speed, self.t,
                             auto_land=mode == AUTO and auto.flying(M.MAV_CMD_NAV_LAND))
            avoid = None
            if self.fence.enabled():
                fence, pos = self.fence, b.position
                avoid = lambda vn, ve, vd, acc: fence.avoid(pos, vn, ve, vd, acc)  # noqa: E731
            want = nav.wanted_velocity(b, mode, landing, dt, u,
                                       self.params.values["LAND_ALT_LOW"] / 100, avoid)
        position_hold = self.armed and mode not in DRIFT_MODES
        wind = (u["SIM_WIND_N"], u["SIM_WIND_E"]) if position_hold else (0.0, 0.0)
        if b.fly(want[0], want[1], want[2], dt, u["WPNAV_ACCEL"] / 100, wind,
                 u["SIM_AIRSPEED_MAX"], falling=not self.armed):
            self._touchdown()
        nav.turn_step(b, mode, self.landed, dt)
        self._consume(dt)

    def _touchdown(self) -> None:
        if self.landed:
            return
        self.landed = True
        self.ground_since = self.t
        self.body.stop()
        self.nav.takeoff_done()
        if not self.armed:
            self.event("landed")
        else:  # in LAND/RTL the land detector disarms LAND_DETECT_S later (see _step)
            self.event("touchdown")

    def _consume(self, dt: float) -> None:
        """Battery draw, AC_Sprayer's outputs, and the tank's flow from the pump output's PWM
        (the mission's vehicles.pump_servo, whatever function that output has)."""
        if self.armed:
            self.battery.update(dt, self.landed, self.body.ground_speed)
        sprayer, out = self.sprayer, self.outputs
        if sprayer.active:  # DO_SPRAYER on
            frac = sprayer.update(self.t, self.body.ground_speed)
            if sprayer.running:  # AC_Sprayer drives its outputs (pump and spinner)
                out.sprayer(frac if sprayer.spraying else None)
        pump = out.fraction(out.pump)
        if pump <= 0.0:
            self.spray_fraction = 0.0
            return
        self.spray_fraction, emptied = self.tank.draw(pump, self.params.used["SIM_PUMP_LPS"], dt)
        if emptied:
            self.text(M.MAV_SEVERITY_WARNING, "Sprayer: tank empty")  # the pump runs dry

    def _timers(self) -> None:
        if not self.ekf_ready and self.t - self.t_boot >= self.cfg.boot_s:
            self.ekf_ready = True
            self.text(M.MAV_SEVERITY_INFO, self.flavour.ekf_ready_text)
        if not self.home_sent and self.home_known():
            self.home_sent = True  # SITL: origin and home are set ~20 s into its 41 s boot
            self.broadcast(self.build(M.MAVLINK_MSG_ID_HOME_POSITION))
            self.broadcast(self.build(M.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN))
        if self.t >= self.unsolicited.next_t:
            self.unsolicited.update(self)
        if self.armed and self.landed and self.nav.climb_to is None:  # auto-disarm on the ground
            delay = self.params.values.get("DISARM_DELAY", 10)
            if delay > 0 and self.t - max(self.arm_t, self.ground_since) >= delay:
                self.disarm(why="auto")
        self._failsafes()
        self.flavour.timers(self)

    # ------------------------------------------------------------------ failsafe responses
    def _failsafes(self) -> None:
        p = self.params.values  # plain dict: hot path
        # GCS failsafe
        fs = int(p["FS_GCS_ENABLE"])
        if fs and self.armed and self.last_gcs_hb is not None and not self.gcs_failsafe and \
                self.t - self.last_gcs_hb > p["FS_GCS_TIMEOUT"]:
            self.gcs_failsafe = True
            self.event(f"gcs failsafe at {self.where()}")
            self.text(M.MAV_SEVERITY_WARNING, "GCS Failsafe")  # severity 4, as SITL
            if self.landed:
                self.disarm(why="gcs failsafe")
            elif fs == 2 and self.mode == AUTO and self.auto.running:
                pass  # 2: continue the mission in AUTO
            else:
                self._failsafe_mode(FS_ACTION.get(fs, RTL), "gcs failsafe")
        # battery failsafe
        if not self.batt_failsafe and self.battery.low():
            self.batt_failsafe = True
            self.text(M.MAV_SEVERITY_CRITICAL, f"Battery 1 is low {self.battery.voltage():.2f}V "
                      f"used {self.battery.consumed_mah:.0f} mAh")
            act = int(p["BATT_FS_LOW_ACT"])
            if act == 5 and self.armed:  # 5: terminate (motors off)
                self.disarm(force=True, why="battery failsafe terminate")
            elif act and self.armed and not self.landed:
                self._failsafe_mode(BATT_ACTION.get(act, RTL), "battery failsafe")
        # fence: a breach triggers FENCE_ACTION once; it clears when back inside (as AC_Fence)
        fence = self.fence
        if self.armed and fence.enabled():
            pos = self.body.position
            why = fence.breach(pos)
            if not why:
                if self.fence_breached:
                    self.fence_breached = False
                    self.event("fence breach cleared")
            elif not self.landed and not self.fence_breached:
                self.fence_breached = True
                self.event(f"fence breach {why} at {self.where()}")
                self.text(M.MAV_SEVERITY_CRITICAL, f"Fence Breach: {why}")
                act = int(p["FENCE_ACTION"])
                if act in (1, 3, 4, 6) and fence.breach_distance(pos) > FENCE_GIVE_UP_M:
                    act = 2  # Copter::fence_check: too far outside to come back -> LAND
                if act and not self.set_mode(LAND if act == 2 else BRAKE if act == 4 else RTL,
                                             "fence breach"):
                    self.set_mode(LAND, "fence breach")


    def _failsafe_mode(self, mode: Mode, reason: str) -> None:
        """A failsafe's mode, or LAND if it is refused; a failsafe LAND first holds its height
        for LAND_PAUSE_S (Copter's set_mode_land_with_pause) while it brakes."""
        was = self.mode
        if not self.set_mode(mode, reason):
            self.set_mode(LAND, reason)
        if self.mode == LAND and was != LAND:
            self.land_pause_until = self.t + LAND_PAUSE_S


def _mode_name(mode: Mode) -> str | None:
    return MODE_NAMES.get(mode)


Vehicle._handlers = {  # message type -> handler method name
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
COMMANDS = {  # MAV_CMD -> handler method name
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
