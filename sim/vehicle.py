"""One emulated copter: composes the autopilot's parts and keeps the glue between them — message
and command dispatch, modes, arming, the failsafe responses, the physics step's order.

The parts own their state: ``body`` (sim/physics.py), ``nav`` (sim/navigator.py, every target),
``outputs`` (sim/outputs.py), ``sprayer`` (sim/sprayer.py), ``tank`` (sim/tank.py), ``battery``
(sim/battery.py), ``fence`` (sim/fence.py), ``auto`` (sim/auto.py, the mission store and AUTO);
``flavour`` (sim/flavour.py, or PX4's in sim/px4.py) is what clients see of the autopilot.
The vehicle never touches sockets or wall time: the emulator feeds it decoded messages with
``handle(msg, channel)``, advances it with ``update(t)`` (simulated seconds) and sends what is
due with ``emit(channel)``. Behaviour follows ArduCopter 4.7 SITL (docs/autopilot-notes.md#arducopter).

The glue is split by job into mixins: sim/messages.py (inbound messages), sim/commands.py
(MAV_CMDs and their ACKs) and sim/failsafes.py (the failsafe responses).
"""

from __future__ import annotations

import functools
import math
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path

from cropduster.geo import GeoOrigin, degE7
from cropduster_sim import telemetry
from cropduster_sim.auto import LANDING_COMMANDS, Auto, new_store
from cropduster_sim.battery import Battery
from cropduster_sim.channel import Channel
from cropduster_sim.commands import COMMANDS, CommandHandlers
from cropduster_sim.consts import (
    ACCEPTED,
    ALT_HOLD,
    AUTO,
    FAILED,
    GUIDED,
    LAND,
    MODE_NAMES,
    RTL,
    STABILIZE,
    M,
    Mode,
)
from cropduster_sim.counters import BoundedCounter
from cropduster_sim.failsafes import FailsafeResponses
from cropduster_sim.fence import Fence
from cropduster_sim.flavour import ArduPilot
from cropduster_sim.messages import MessageHandlers
from cropduster_sim.mission_proto import FENCE, MISSION, Item, MissionItemInt, MissionTransfers
from cropduster_sim.navigator import Navigator
from cropduster_sim.onboard import Onboard
from cropduster_sim.outputs import Outputs
from cropduster_sim.params import ParamTable, ardupilot_specs
from cropduster_sim.physics import MAX_DT, PHYSICS_DT, Body
from cropduster_sim.sprayer import Sprayer
from cropduster_sim.tank import Tank
from cropduster_sim.wind import air_at

FALL_M_S = 10.0  # disarmed in the air: it falls
DRIFT_MODES = (STABILIZE, ALT_HOLD)  # no position hold: they drift with the wind


@dataclass(frozen=True)
class VehicleConfig:
    """Identity and start state of one vehicle: system id, home (EKF origin), boot period."""

    system_id: int
    home: GeoOrigin
    boot_s: float = 41.0
    heading_deg: float = 0.0
    params: tuple[tuple[str, float], ...] = ()  # applied at boot, as SITL's --defaults
    workdir: Path | None = None  # its scripts/ folder and FTP root (None: neither)
    scripting: bool = True  # built with Lua scripting (scripts load at boot)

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


class Vehicle(MessageHandlers, CommandHandlers, FailsafeResponses):
    """An ArduCopter-like autopilot. Positions are NED metres from the EKF origin; time is
    simulated seconds. Handler, command and builder tables name methods, so a subclass's
    ``_h_*`` / ``_c_*`` / ``_b_*`` override is the one dispatched."""

    vehicle_type = M.MAV_TYPE_QUADROTOR
    stats: Stats
    cfg: VehicleConfig

    def __init__(self, cfg: VehicleConfig, t0: float = 0.0, flavour: ArduPilot | None = None) -> None:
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
        self.onboard = Onboard(self, cfg.workdir, cfg.scripting)  # FTP, Lua, reboot (sim/onboard.py)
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
        self._handle = {
            k: getattr(self, name) for k, name in self._handlers.items() if k not in fl.ignored_messages
        }
        self._commands = {c: getattr(self, name) for c, name in COMMANDS.items()}
        for c, fn in fl.commands().items():
            if fn is None:
                self._commands.pop(c, None)
            else:
                self._commands[c] = functools.partial(fn, self)  # fn(v, p, frame, ch)
        self._builders = {
            mid: (getattr(self, name) if hasattr(self, name) else lambda fn=fn: fn(self))
            for mid, (name, fn) in telemetry.BUILDERS.items()
        }

    def _apply_params(self, values) -> None:
        """Boot-time values (a .parm file): stored as PARAM_SET stores them; a name this
        autopilot does not have is a ValueError naming it."""
        for name, value in values:
            if self.params.set(name, value, clamp=False) is None:
                raise ValueError(f"--params: {name} = {value!r}: no such parameter on {type(self).__name__}")

    def attach(self, ch: Channel) -> None:
        if not self.ever_attached:  # SITL boots when its first client connects
            self.ever_attached = True
            self.t_boot = self.ground_since = self.t
            self.unsolicited.reset(self.t)
            self.ekf_ready = self.home_sent = False
            self.onboard.boot()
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

    def item_ned(self, it: MissionItemInt) -> tuple[float, float, float]:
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

    def _home_item(self) -> MissionItemInt:
        return Item(
            0,
            0,
            0,
            M.MAV_FRAME_GLOBAL,
            M.MAV_CMD_NAV_WAYPOINT,
            0,
            1,
            0,
            0,
            0,
            0,
            degE7(self.home.lat_deg),
            degE7(self.home.lon_deg),
            self.home.alt_m,
            MISSION,
        )

    # ------------------------------------------------------------------ outbound
    def broadcast(self, msg: object) -> None:
        for ch in list(self.channels):
            ch.send(msg)

    def text(self, severity: int, s: str) -> None:
        """STATUSTEXT to every client (and kept for tests/logs)."""
        self.statustexts.append((self.t, severity, s))
        for msg in telemetry.statustexts(severity, s):
            self.broadcast(msg)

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
        ch.scheduler.run(
            self.t, self.build, ch.send, self._param_values, self.flavour.param_count(self), self._emit_error
        )

    def _param_values(self, start: int, stop: int) -> list:
        return self.flavour.param_values(self, start, stop)

    def _emit_error(self, mid: int, exc: Exception) -> None:
        self.stats.errors[f"emit:{mid}:{type(exc).__name__}"] += 1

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
                return self.flavour.arm_refused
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
        self.flavour.disarmed(self, why)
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
        self.event(f"mode {MODE_NAMES.get(prev)}->{MODE_NAMES.get(mode)} {reason}".strip())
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
            nav.rtl_stage == "land" and (mode == RTL or auto_landing)
        )
        if self.landed and self.armed and nav.climb_to is not None and self.t >= nav.liftoff_t:
            self.landed = False  # motors spooled up: the takeoff climb begins
        if self.landed or not self.armed:
            if self.armed or self.landed:  # on the ground
                b.stop()
                if self.landed:
                    b.d = max(b.d, 0.0)
                detected = self.t - self.ground_since >= self.flavour.land_disarm_s(self)
                if self.armed and mode in (LAND, RTL) and detected:
                    self.event("landed")
                    self.disarm(why="landed")
                self._consume(dt)
                return
            want = (0.0, 0.0, FALL_M_S)  # forced disarm in the air: it falls
            b.vd = FALL_M_S
        else:
            if mode == RTL or auto_landing:
                nav.rtl_step(
                    b,
                    auto.rtl_target(self),
                    u["RTL_ALT"] / 100,
                    max(self.params.values["RTL_LOIT_TIME"], 0) / 1e3,
                    b.ground_speed,
                    self.t,
                    auto_land=mode == AUTO and auto.flying(M.MAV_CMD_NAV_LAND),
                )
            avoid = None
            if self.fence.enabled():
                fence, pos = self.fence, b.position
                avoid = lambda vn, ve, vd, acc: fence.avoid(pos, vn, ve, vd, acc)  # noqa: E731
            want = nav.wanted_velocity(
                b, mode, landing, dt, u, self.params.values["LAND_ALT_LOW"] / 100, avoid
            )
        position_hold = self.armed and mode not in DRIFT_MODES
        # SIM_WIND_N/E plus SITL's SIM_WIND_SPD/DIR, lagged by SIM_WIND_TC, SIM_WIND_TURB (sim/wind.py)
        wind = air_at(self, dt, not self.landed, felt=position_hold)
        if b.fly(
            want[0],
            want[1],
            want[2],
            dt,
            u["WPNAV_ACCEL"] / 100,
            wind,
            u["SIM_AIRSPEED_MAX"],
            falling=not self.armed,
        ):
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
        # armed: in LAND/RTL the land detector disarms it later (flavour.land_disarm_s, _step)
        self.event("touchdown" if self.armed else "landed")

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
        pump = self.tank.flow_fraction(out.pwm[out.pump], out.fraction(out.pump))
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
        self.onboard.update()
