"""The planner service (`cropduster fly`): the Controller flying a team of real vehicles.

One asyncio loop holds: a task per drone (cropduster.link: connect, prepare, take off, then the
latest setpoint streamed by the link and the pump driven by a latest-value task), the sensor
ingest (cropduster.sensors.ingest: UDP, TCP lines or a CSV file, a bounded queue), and the controller
tick every `Controller.period_s` mission seconds (goals on the mission's goal period inside it).

Mission clock: t = (monotonic - start) x `speedup` (the vehicles' simulation speedup; 1 for
hardware). Tick k runs at t_k = k x period_s and everything it decides is keyed on t_k, not on
the wall, so decisions.jsonl is a function of what the tick observed. Readings are validated and
logged at the tick they arrive by, and handed to the controller once per `sensors.period_s`
(the estimate assimilates one sensor period at a time, as in `simulate`, whatever the bursts).
A drone counts as linked only once it flies under our control (before that it is outside the
coverage); its telemetry time is the link's last message on the mission clock. The planner
keeps each tank's level
itself (the acknowledged pump fraction x vehicles.spray_max_rate per tick, emptied at once by
the vehicle's "tank empty" text, full again after vehicles.refill_s + REFILL_MARGIN_S landed and
disarmed at home, when the emulator's crew has refilled it).

Each reading keeps its own arrival time (stamped by the ingest queue on the mission clock), so
the backlog a stalled planner drains is validated and fed as the input it was, never as late input.
A drone the link's progress watchdog sees not moving toward its target is treated as a lost link
(out of the coverage, pump off) and logged as a `no_progress` intervention; the vehicles' own
clocks (cropduster.service.clocks) are compared with --speedup and a mismatch stops the flight.

Stop (SIGINT/SIGTERM, also while connecting; --duration reached; a speedup mismatch): every pump
off, then RTL or LAND (`run.at_end`, default rtl) for every drone still armed, logs closed,
summary.json and the figures written, exit 0 (2 for the mismatch, 1 for a pump-off not confirmed).
"""

from __future__ import annotations

import asyncio
import bisect
import contextlib
import logging
import math
import signal
import sys
import threading
import time
from asyncio import CancelledError
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from cropduster.controller_io import Commands, EventKind, Observations
from cropduster.config import Mission
from cropduster.control import Controller
from cropduster.errors import ConfigError, LinkError
from cropduster.sensors.ingest import Malformed, ReadingQueue, SensorSpec, open_sensors
from cropduster.link.codec import frame_payload
from cropduster.link.connect import open_vehicle
from cropduster.link.vehicle import LinkConfig, Setpoint, VehicleLink
from cropduster.service.rundir import RunDirectory, decision_record
from cropduster.sensors import Reading, ReadingValidator
from cropduster.service.clocks import ClockCheck

__all__ = ["ServiceConfig", "MissionClock", "Drone", "Service", "fly", "estimate_summary"]

log = logging.getLogger(__name__)
RATE_STEP = 0.01  # pump fractions are sent in steps of 1 % (PWM resolution is ~0.1 %)
HOME_RADIUS_M = 3.0  # landed this near its home, a drone can be refilled
REFILL_MARGIN_S = 2.0  # counted full this long after refill_s: the crew's clock is not ours
# The spray gate looks this far ahead along the measured velocity (mission s): the watchdog's
# period plus a pump command's round trip, so the pump is off before the footprint leaves the
# field or reaches a no-spray margin, whenever the next controller tick comes.
GATE_LOOKAHEAD_S = 0.3


def _arrival(item: tuple[float, Reading]) -> float:
    return item[0]


def _heartbeat_autopilot_field(frame: bytes) -> int | None:
    """MAV_AUTOPILOT of an autopilot's HEARTBEAT frame (MAVLink 1 or 2), None for any other
    frame or a GCS's (MAV_AUTOPILOT_INVALID 8, MAV_TYPE_GCS 6)."""
    got = frame_payload(frame)
    if got is None or got[0] != 0:
        return None
    payload = got[1].ljust(9, b"\0")  # custom_mode u32, type, autopilot, base_mode, ...
    mav_type, autopilot = payload[4], payload[5]
    return None if mav_type == 6 or autopilot == 8 else autopilot


@dataclass(frozen=True)
class ServiceConfig:
    """One run of the service. Durations in mission seconds unless named wall."""

    mission: Mission
    vehicles: tuple[str, ...]
    out: Path
    sensors: SensorSpec | None = None
    duration_s: float | None = None  # default run.t_end_s
    speedup: float = 1.0
    signing_key: bytes | None = None
    autopilot: str = "auto"  # forced backend; refused if a vehicle's HEARTBEAT says otherwise
    gcs_out: str | None = None
    gcs_sysid: int = 255  # our heartbeat's system id: the vehicles' SYSID_MYGCS / MAV_GCS_SYSID
    queue_size: int = 100_000
    connect_timeout_s: float = 30.0
    ekf_timeout_s: float = 120.0
    at_end: str | None = None  # "rtl" | "land"; default the mission's run.at_end
    figures: bool = True
    # Lloyd stops when no goal moves more than this x the field's diagonal (2.5 cm on the demo
    # field; simulate's 1e-6 is 0.25 mm, a precision no drone flies and 3x the iterations)
    lloyd_tol: float = 1e-4

    def __post_init__(self) -> None:
        n = int(self.mission.vehicles.count)
        if len(self.vehicles) != n:
            raise ConfigError("--vehicle", list(self.vehicles),
                              f"{len(self.vehicles)} given, the mission's [vehicles] has count = {n}"
                              " (one --vehicle per drone, in the order of vehicles.initial_m)")
        if not (math.isfinite(self.speedup) and self.speedup > 0):
            raise ConfigError("--speedup", self.speedup, "must be a positive number")
        if self.duration_s is not None and not (math.isfinite(self.duration_s)
                                                and self.duration_s > 0):
            raise ConfigError("--duration", self.duration_s, "must be a positive number of seconds")
        if self.at_end is None:
            object.__setattr__(self, "at_end", str(self.mission.run.at_end))
        if self.at_end not in ("rtl", "land"):
            raise ConfigError("run.at_end", self.at_end, "must be 'rtl' or 'land'")
        if not (isinstance(self.gcs_sysid, int) and 1 <= self.gcs_sysid <= 255):
            raise ConfigError("--gcs-sysid", self.gcs_sysid, "must be an integer in 1..255")

    def check_spellings(self) -> None:
        """Every --vehicle and --gcs-out connection string parses (ConfigError naming the first
        that does not): checked before anything is connected."""
        from cropduster.link.transport import parse_connection

        for opt, conns in (("--vehicle", self.vehicles), ("--gcs-out", (self.gcs_out,))):
            for conn in conns:
                if conn is None:
                    continue
                try:
                    parse_connection(conn)
                except ValueError as exc:
                    raise ConfigError(opt, conn, str(exc).split(": ", 1)[-1]) from None


class MissionClock:
    """Mission seconds = monotonic wall seconds since start x speedup."""

    def __init__(self, speedup: float) -> None:
        self.speedup = float(speedup)
        self.t0 = time.monotonic()

    def now(self) -> float:
        return (time.monotonic() - self.t0) * self.speedup

    def at(self, monotonic_s: float | None) -> float:
        return -math.inf if monotonic_s is None else (monotonic_s - self.t0) * self.speedup

    async def sleep_until(self, t_s: float) -> None:
        delay = self.t0 + t_s / self.speedup - time.monotonic()
        if delay > 0:
            await asyncio.sleep(delay)


def estimate_summary(ctrl: Controller, area_model: float) -> dict[str, float]:
    """The estimate in a few numbers: points, sum, max, and the estimated pest amount (model
    units: the estimator's own integral, or the mean reading x the field's area)."""
    pts, vals = ctrl.density.density()
    est = getattr(ctrl.density, "estimator", None)
    if not len(vals):
        return {"points": 0, "sum": 0.0, "max": 0.0, "amount": 0.0}
    amount = float(est.amount()) if est is not None else float(np.mean(vals)) * area_model
    return {"points": len(vals), "sum": float(np.sum(vals)), "max": float(np.max(vals)),
            "amount": amount}


@dataclass
class Drone:
    """One team member: its link, our view of its tank, and its current long action."""

    index: int
    link: VehicleLink
    home_m: np.ndarray
    alt_m: float
    payload: float
    ready: bool = False  # flying under our control at least once
    action: asyncio.Task | None = None
    want_rate: float = 0.0  # pump fraction 0..1
    errors: list[str] = field(default_factory=list)
    landed_since: float | None = None
    _texts_seen: int = 0
    _inflight: asyncio.Task | None = None
    _unsure: bool = False  # the vehicle's pump may differ from the last acknowledged rate
    _stopped: bool = False  # the run is ending: no pump command but the stop's own
    _pump_wake: asyncio.Event = field(default_factory=asyncio.Event)

    @property
    def busy(self) -> bool:
        return self.action is not None and not self.action.done()

    @property
    def stuck(self) -> bool:
        """Flying on our targets (not landed, not in a take-off, RTL or LAND of ours) and the
        link's progress watchdog says it is not moving toward them. The watchdog's verdict is
        only its own while the link flies: a drone that landed is not stuck."""
        return self.ready and self.link.flying and not self.busy \
            and not self.link.state.progress_ok

    def start(self, coro, what: str) -> None:
        if self.busy:
            self.action.cancel()
        self.action = asyncio.get_running_loop().create_task(self._guard(coro, what))

    async def _guard(self, coro, what: str) -> None:
        try:
            await coro
        except LinkError as exc:
            self.note(f"{what} failed: {exc}")

    def note(self, what: str) -> None:
        self.errors.append(what)
        self.link.event(what)
        print(f"cropduster fly: vehicle {self.index + 1}: {what}", file=sys.stderr, flush=True)

    async def takeoff(self, prepare: bool) -> None:
        if prepare:
            await self.link.prepare()
        await self.link.arm_and_takeoff(self.alt_m)
        self.ready = True

    def set_rate(self, fraction: float) -> None:
        if self._stopped:  # the stop has turned the pump off: nothing overrides it
            return
        f = float(np.clip(round(fraction / RATE_STEP) * RATE_STEP, 0.0, 1.0))
        if f != self.want_rate:
            self.want_rate = f
            if f == 0.0 and self._inflight is not None and not self._inflight.done():
                self._inflight.cancel()  # pump off goes now, not after an unanswered command
            self._pump_wake.set()

    async def pump(self) -> None:
        """Drive the pump to the latest wanted fraction (one command in flight at a time; a
        pump-off cancels the one in flight)."""
        while True:
            await self._pump_wake.wait()
            self._pump_wake.clear()
            if self._stopped:
                return
            want = self.want_rate
            known = not self._unsure and want == self.link.state.spray_rate
            if known or (self.busy and want > 0):
                continue
            self._inflight = asyncio.get_running_loop().create_task(self.link.set_spray(want))
            self._unsure = True  # sent, maybe obeyed, not yet acknowledged
            try:
                await self._inflight
                self._unsure = False
            except asyncio.CancelledError:
                if asyncio.current_task().cancelling():
                    raise
                self._pump_wake.set()
            except LinkError as exc:
                self.note(f"pump {want:.2f} not confirmed: {exc}")
                self._pump_wake.set()
                await asyncio.sleep(0.05)

    async def stop_pump(self, timeout_wall_s: float) -> None:
        """End the pump task's commands: none is sent after this returns (the one in flight is
        cancelled and waited for), so the stop's own pump-off is the vehicle's last. Cancelling
        the pump task alone is not enough: on Python 3.11 a cancel that lands with the ACK is
        swallowed by wait_for, and the task would go on to send the rate it wanted next."""
        self._stopped = True
        self.want_rate = 0.0
        self._pump_wake.set()
        t = self._inflight
        if t is not None and not t.done():
            t.cancel()
            await asyncio.wait([t], timeout=timeout_wall_s)

    async def watchdog(self, period_wall_s: float, gate: Callable[[Drone], str] | None = None) -> None:
        """Between the controller's ticks: pump off as soon as the link goes quiet for
        vehicles.link_timeout_s, or the spray gate (`gate`: why this drone may not spray where it
        is or soon will be, "" if it may) forbids it, or the link's progress watchdog says it is not
        moving toward its target (ignored: outside an enabled fence, or not in GUIDED). A tick
        can come late on a busy machine or at a high speedup; its own safety layer says the same
        when it comes."""
        while True:
            await asyncio.sleep(period_wall_s)
            if not self.ready:
                continue
            if not self.link.link_ok and (self.want_rate > 0 or self._unsure):
                self.link.event("link quiet: pump off")
                self.set_rate(0.0)
            elif self.stuck and self.want_rate > 0:
                self.link.event("no progress toward the target: pump off")
                self.set_rate(0.0)
            elif gate is not None and self.want_rate > 0 and (why := gate(self)):
                self.link.event(f"spray gate between ticks ({why}): pump off")
                self.set_rate(0.0)

    def tank_text(self) -> bool:
        """True once the vehicle said its tank ran dry (new texts only)."""
        texts = self.link.state.texts
        new, self._texts_seen = texts[self._texts_seen:], len(texts)
        return any("tank empty" in t.lower() for t in new)


class Service:
    """The run: links, ingest, controller tick, run directory (see the module doc)."""

    def __init__(self, cfg: ServiceConfig, *, links: Sequence[VehicleLink] = (),
                 clock: MissionClock | None = None) -> None:
        self.cfg = cfg
        m = cfg.mission
        self.mission = m
        self.ctrl = Controller(m, lloyd_tol=cfg.lloyd_tol)
        self.period_s = self.ctrl.period_s
        self.duration_s = float(cfg.duration_s if cfg.duration_s is not None else m.run.t_end_s)
        self.clock = clock or MissionClock(cfg.speedup)
        self.run = RunDirectory(cfg.out)
        self.validator = ReadingValidator(m)
        self.queue = ReadingQueue(cfg.queue_size, on_overflow=self._overflowed,
                                  clock=lambda: self.clock.now())
        self.ts = float(m.field.time_scale_s)
        self.max_rate = float(m.vehicles.spray_max_rate)
        self.area_model = float(m.field.polygon.area) / float(m.field.scale_m) ** 2
        self.links = list(links)
        self.drones: list[Drone] = []
        self.stop = asyncio.Event()
        self.t = 0.0
        self.lags: list[float] = []
        self.series: dict[str, list] = {"t": [], "total": [], "amount_estimate": []}
        self.frames: list[tuple[float, np.ndarray, np.ndarray, np.ndarray, np.ndarray]] = []
        self._frame_times = list(np.linspace(0.0, self.duration_s, 61)[1:])
        self._next_frame = 0
        self._closers: list[Callable[[], None]] = []
        self._gcs = None
        self._mavsdk_log = None
        self.stop_reason = ""
        self.pump_off_refused: list[int] = []  # drones whose pump-off the stop could not confirm
        self.clocks: list[ClockCheck] = []  # each vehicle's clock rate (fed by its frames)
        self.speedup_mismatch = ""  # one line naming both speedups, when the vehicles' differs
        self._stuck: list[dict[str, Any]] = []  # this tick's no-progress interventions
        self._last_seen: dict[int | str, float] = {}
        # validated readings (with the mission time they were received at) for the controller:
        # released at the first tick at or after their arrival, once per sensor period
        self._pending: list[tuple[float, Reading]] = []
        self._feed_period = max(float(m.sensors.period_s), self.period_s)
        self._next_feed = 0.0
        self.missed = 0  # sensor samples that never arrived (lost before our socket: counted)

    # ------------------------------------------------------------------ set-up
    def link_config(self, conn: str, autopilot: str | None = None) -> LinkConfig:
        v, sp = self.mission.vehicles, self.cfg.speedup
        return LinkConfig(connection=conn, origin=self.mission.field.origin,
                          autopilot=autopilot or self.cfg.autopilot, system_id=self.cfg.gcs_sysid,
                          signing_key=self.cfg.signing_key,
                          speedup=sp, pump_servo=int(v.pump_servo),
                          connect_timeout_s=self.cfg.connect_timeout_s,
                          ekf_timeout_s=self.cfg.ekf_timeout_s,
                          link_timeout_s=float(v.link_timeout_s),
                          spray_method=v.pump_method, link_loss_action=v.link_loss_action,
                          gcs_failsafe_timeout_s=float(v.gcs_failsafe_timeout_s),
                          tlog=self.run.tlog_pattern())

    async def connect(self) -> None:
        """Every vehicle connected, or a LinkError naming the first that is not (all closed)."""
        if not self.links:
            results = await asyncio.gather(*(self._open(c) for c in self.cfg.vehicles),
                                           return_exceptions=True)
            bad = [r for r in results if isinstance(r, BaseException)]
            if bad:
                for r in results:
                    if isinstance(r, VehicleLink):
                        await r.close()
                first = next((r for r in bad if isinstance(r, ConfigError)), bad[0])
                if isinstance(first, CancelledError):
                    raise first
                raise first if isinstance(first, LinkError | ConfigError) else LinkError(str(first))
            self.links = list(results)
        v = self.mission.vehicles
        home = np.asarray(v.initial_m, dtype=float).reshape(-1, 2)
        self.drones = [Drone(i, link, home[i], float(v.altitude_m), float(v.payload))
                       for i, link in enumerate(self.links)]
        sysids = [d.link.state.system_id for d in self.drones]
        if len(set(sysids)) != len(sysids):
            raise LinkError(f"two --vehicle connections reach the same system id ({sysids})")
        self.clocks = [ClockCheck(self.cfg.speedup) for _ in self.drones]
        for d, c in zip(self.drones, self.clocks, strict=True):
            listeners = getattr(d.link, "frame_listeners", None)
            if listeners is not None:
                listeners.append(c.frame)

    async def _open(self, conn: str) -> VehicleLink:
        """One vehicle on the backend its HEARTBEAT names (3 ArduPilot, 12 PX4), or the forced
        --autopilot; a forced one that the HEARTBEAT contradicts is refused (ConfigError), one
        the HEARTBEAT does not name is obeyed. A forced px4 is connected at once (no probe
        link first: its heartbeats stopping would look like a lost GCS) and its HEARTBEAT read
        from the frames."""
        forced = self.cfg.autopilot
        if forced == "px4":
            self._quiet_mavsdk()
            link = await open_vehicle(self.link_config(conn, "px4"))
            said = await self._heartbeat_autopilot(link)
        else:
            link = await open_vehicle(self.link_config(conn, "ardupilot"))
            said = link.state.autopilot
        if forced != "auto" and said in ("ardupilot", "px4") and said != forced:
            await link.close()
            raise ConfigError("--autopilot", forced, f"vehicle {conn} says {said} in its HEARTBEAT")
        if forced == "px4" or said != "px4":
            return link
        await link.close()  # auto: the PX4 backend for a PX4 HEARTBEAT
        self._quiet_mavsdk()
        return await open_vehicle(self.link_config(conn, "px4"))

    async def _heartbeat_autopilot(self, link: VehicleLink) -> str:
        """The autopilot a connected link's vehicle names in its next HEARTBEAT, from the raw
        frames ("" if none within the connect timeout or the backend has no frames)."""
        listeners = getattr(link, "frame_listeners", None)
        if listeners is None:
            return ""
        got: asyncio.Future = asyncio.get_running_loop().create_future()

        def listen(frame: bytes) -> None:
            kind = _heartbeat_autopilot_field(frame)
            if kind is not None and not got.done():
                got.set_result({3: "ardupilot", 12: "px4"}.get(kind, f"autopilot-{kind}"))

        listeners.append(listen)
        try:
            return await asyncio.wait_for(got, self.cfg.connect_timeout_s / self.cfg.speedup)
        except TimeoutError:
            return ""
        finally:
            listeners.remove(listen)

    def _quiet_mavsdk(self) -> None:
        """MAVSDK's own log (debug lines by the hundred) to mavsdk.log in the run directory, not
        to our stderr."""
        if self._mavsdk_log is not None:
            return
        try:
            from mavsdk import logging as mavsdk_logging
        except ImportError:  # the PX4 link says so itself
            return
        fh = open(self.run.out / "mavsdk.log", "a", encoding="utf-8")  # noqa: SIM115
        lock = threading.Lock()

        def write(level, message: str, file: str | None, line: int) -> bool:
            with lock:
                if not fh.closed:
                    fh.write(f"{getattr(level, 'name', level)} {message}\n")
                    fh.flush()
            return True  # handled: not printed

        mavsdk_logging.log_subscribe(write)
        self._mavsdk_log = fh

        def close() -> None:
            with contextlib.suppress(Exception):
                mavsdk_logging.log_unsubscribe()
            with lock:
                fh.close()

        self._closers.append(close)

    async def open_gcs(self) -> None:
        if not self.cfg.gcs_out:
            return
        from cropduster.link.transport import make_transport, parse_connection

        try:
            ep = parse_connection(self.cfg.gcs_out)
        except ValueError as exc:
            raise ConfigError("--gcs-out", self.cfg.gcs_out, str(exc)) from None
        self._gcs = make_transport(ep, lambda data: None)
        await self._gcs.open()
        for d in self.drones:
            listeners = getattr(d.link, "frame_listeners", None)
            if listeners is not None:
                listeners.append(self._gcs.send)
            else:
                d.note("telemetry not forwarded to --gcs-out (this backend has no raw frames)")

    def _overflowed(self, item) -> None:
        self.run.reading(self.t, item, "rejected", "overflow")

    # ------------------------------------------------------------------ the tick
    def observe(self, t_s: float, readings: Sequence[Reading]) -> Observations:
        n = len(self.drones)
        pos = np.zeros((n, 2))
        vel = np.zeros((n, 2))
        pay = np.zeros(n)
        seen = np.full(n, -math.inf)
        landed = np.zeros(n, dtype=bool)
        self._stuck = self.no_progress()  # this tick's verdicts (the links' go on meanwhile)
        stuck = {iv["vehicle"] for iv in self._stuck}
        for d in self.drones:
            s, i = d.link.state, d.index
            pos[i] = (s.x_m, s.y_m) if s.x_m is not None and s.y_m is not None else d.home_m
            vel[i] = (s.vx_m_s, s.vy_m_s)
            landed[i] = not s.armed
            if d.ready and i not in stuck:  # not progressing: out of the coverage as if unheard
                seen[i] = min(self.clock.at(s.last_telemetry_wall), t_s)
            self._tank(d, t_s, landed[i], pos[i])
            pay[i] = d.payload
        return Observations(pos, vel, pay, seen, readings, landed)

    def _tank(self, d: Drone, t_s: float, landed: bool, pos: np.ndarray) -> None:
        full = float(self.mission.vehicles.payload)
        d.payload = max(d.payload - d.link.state.spray_rate * self.max_rate * self.period_s
                        / self.ts, 0.0)
        if d.tank_text():
            d.payload = 0.0
        home = float(np.hypot(*(pos - d.home_m))) <= HOME_RADIUS_M
        if landed and home and d.ready:
            d.landed_since = t_s if d.landed_since is None else d.landed_since
            due = float(self.mission.vehicles.refill_s) + REFILL_MARGIN_S
            if t_s - d.landed_since >= due and d.payload < full:
                d.payload = full
                d.link.event("refilled")
        else:
            d.landed_since = None

    def ingest(self, t_s: float) -> list[Reading]:
        """Validate everything queued as received at mission time t_s (replay: the recorded
        receive time) and log every item with its verdict."""
        return self._validate(t_s, self.queue.drain())

    def _validate(self, t_s: float, items: Sequence[object]) -> list[Reading]:
        # the sensor clock's offset is the validator's one rule (cropduster.sensors.checks)
        checked = self.validator.check([x for x in items if not isinstance(x, Malformed)], t_s)
        period = float(self.mission.sensors.period_s)
        for x in items:
            if isinstance(x, Malformed):
                self.run.reading(t_s, x, "rejected", f"malformed: {x.reason}")
                continue
            t = getattr(x, "t", None)  # every arrival counts as arrived, accepted or not
            if not (isinstance(t, int | float) and math.isfinite(t)):
                continue
            last = self._last_seen.get(x.sensor)
            if last is None or t > last:
                if last is not None and t - last > 1.5 * period:  # samples that never arrived
                    self.missed += int(round((t - last) / period)) - 1
                self._last_seen[x.sensor] = t
        for r in checked.accepted:
            self.run.reading(t_s, r, "accepted")
        for r, why in checked.rejected:
            self.run.reading(t_s, r, "rejected", why)
        if items:
            self.run.flush_readings()
        # to the controller on the mission clock (its estimator then needs no offset of its own)
        return [Reading(r.sensor, t, r.x_m, r.y_m, r.value)
                for r, t in zip(checked.accepted, checked.t_mission_s, strict=True)]

    def apply(self, cmd: Commands) -> None:
        for ev in cmd.events:
            d = self.drones[ev.vehicle]
            if ev.kind is EventKind.PUMP_OFF:
                d.set_rate(0.0)
            elif ev.kind in (EventKind.RTL, EventKind.LAND, EventKind.FAILSAFE):
                d.set_rate(0.0)
                d.start(d.link.finish("land" if ev.kind is EventKind.LAND else "rtl"), ev.kind)
            elif ev.kind is EventKind.TAKEOFF:
                d.start(d.takeoff(False), "takeoff")
        alt = float(self.mission.vehicles.altitude_m)
        for d in self.drones:
            i = d.index
            if not (d.ready and cmd.guided[i]) or d.busy:
                d.set_rate(0.0)
                continue
            (x, y), (vx, vy) = cmd.setpoints_m[i], cmd.setpoint_velocities_m_s[i]
            d.link.set_target(Setpoint(float(x), float(y), alt, float(vx), float(vy)))
            rate = float(cmd.rates[i]) / self.max_rate if self.max_rate > 0 else 0.0
            ok = d.link.link_ok and not d.stuck and not self.spray_gate(d)  # as the
            # watchdog's verdicts between ticks
            d.set_rate(rate if ok else 0.0)

    def no_progress(self) -> list[dict[str, Any]]:
        """The service's own safety interventions this tick: a drone under our control that the
        progress watchdog says is not moving toward its target is out of the coverage (as a lost
        link: no telemetry time in the observations) and its pump is off."""
        out = []
        for d in self.drones:
            if d.stuck:
                why = next((w for _, w in reversed(d.link.events) if w.startswith("no progress:")),
                           "no progress")
                out.append({"rule": "no_progress", "vehicle": d.index,
                            "detail": f"{why}: pump off, out of the coverage"})
        return out

    def spray_gate(self, d: Drone) -> str:
        """Why drone `d` may not spray now (the controller's SprayGate rule: in the field, the
        footprint on it and clear of no-spray zones, tank not empty) at its measured position or
        where its measured velocity takes it within GATE_LOOKAHEAD_S; "" if it may."""
        s = d.link.state
        if s.x_m is None or s.y_m is None:
            return "no_position"
        x, y, ahead = float(s.x_m), float(s.y_m), GATE_LOOKAHEAD_S
        pts = np.array([[x, y], [x + s.vx_m_s * ahead, y + s.vy_m_s * ahead]])
        reasons = self.ctrl.safety.gate.reasons(pts, np.full(2, d.payload))
        return next((r for r in reasons if r), "")

    def tick(self, t_s: float, received_s: float | None = None) -> Commands:
        """One controller tick at mission time t_s: ingest (what arrived by `received_s`,
        default t_s), observe, decide, log, dispatch."""
        obs = self._observe_tick(t_s, received_s)
        return self._dispatch(t_s, self.ctrl.step(t_s, obs), obs)

    async def tick_async(self, t_s: float, received_s: float | None = None) -> Commands:
        """The same tick with the controller's step in a worker thread, so that the links keep
        streaming, beating and listening while a goal update computes (no loop stall)."""
        obs = self._observe_tick(t_s, received_s)
        cmd = await asyncio.to_thread(self.ctrl.step, t_s, obs)
        return self._dispatch(t_s, cmd, obs)

    def receive(self, received_s: float) -> None:
        """Validate and log what is queued as received at mission time `received_s` (replay)."""
        self._hold(received_s, self.ingest(received_s))

    def receive_arrived(self, t_s: float) -> None:
        """Validate and log what is queued, each reading as received at its own arrival (the
        queue's stamp), a controller period's arrivals together at the latest of them: a tick
        that comes late (a stall) takes its backlog as the input it was, not as late input."""
        groups: dict[int, list[tuple[float, object]]] = {}
        for arrival, item in self.queue.drain_timed():  # as logged (ms): a replay groups alike
            a = round(t_s if arrival is None else arrival, 3)
            groups.setdefault(math.floor(a / self.period_s + 1e-9), []).append((a, item))
        for key in sorted(groups):
            g = groups[key]
            rx = max(a for a, _ in g)
            self._hold(rx, self._validate(rx, [x for _, x in g]))

    def _hold(self, received_s: float, readings: list[Reading]) -> None:
        new = [(received_s, r) for r in readings]
        if self._pending and received_s < self._pending[-1][0]:  # kept in arrival order
            for item in new:
                bisect.insort_right(self._pending, item, key=_arrival)
        else:
            self._pending += new

    def _observe_tick(self, t_s: float, received_s: float | None) -> Observations:
        self.t = t_s
        if len(self.queue):
            if received_s is None:  # each reading at its own arrival (a late tick is not late input)
                self.receive_arrived(t_s)
            else:
                self.receive(max(t_s, received_s))
        readings: list[Reading] = []
        if t_s >= self._next_feed - 1e-9:  # the estimate takes one sensor period at a time
            k = bisect.bisect_right(self._pending, t_s + 1e-9, key=_arrival)
            if k:  # a lagging tick leaves many later arrivals queued: no scan over them
                readings = [r for _, r in self._pending[:k]]
                del self._pending[:k]
            while self._next_feed <= t_s + 1e-9:
                self._next_feed += self._feed_period
        return self.observe(t_s, readings)

    def _dispatch(self, t_s: float, cmd: Commands, obs: Observations) -> Commands:
        est = estimate_summary(self.ctrl, self.area_model)
        rec = decision_record(cmd, est)
        if self._stuck:
            rec.setdefault("interventions", []).extend(self._stuck)
        self.run.decision(rec)
        self.apply(cmd)
        self._record(t_s, cmd, est, obs)
        return cmd

    def _record(self, t_s: float, cmd: Commands, est: dict[str, float], obs: Observations) -> None:
        if obs.readings:
            self.series["t"].append(t_s)
            self.series["total"].append(est["sum"])
            self.series["amount_estimate"].append(est["amount"])
        while self._next_frame < len(self._frame_times) and \
                t_s >= self._frame_times[self._next_frame] - self.period_s / 2:
            pts, vals = self.ctrl.density.density()
            self.frames.append((t_s, np.array(pts), np.array(vals), obs.positions_m.copy(),
                                cmd.goals_m.copy()))
            self._next_frame += 1

    # ------------------------------------------------------------------ the run
    async def run_loop(self) -> None:
        k = 0
        while not self.stop.is_set():
            t_k = k * self.period_s
            if t_k > self.duration_s + 1e-9:
                self.stop_reason = "duration"
                break
            await self._sleep_until(t_k)
            if self.stop.is_set():
                break
            now = self.clock.now()
            self.lags.append(max(now - t_k, 0.0))
            await self.tick_async(t_k)
            k += 1
            await asyncio.sleep(0)

    async def watch_clocks(self, period_wall_s: float = 0.25) -> None:
        """Stop the flight (pumps off, RTL/LAND) once a vehicle's own clock runs at a speed off
        --speedup by more than vehicle_clock.TOLERANCE: every time in vehicle seconds (link
        timeouts, refills, the mission clock itself) would be wrong by that factor."""
        while not self.stop.is_set():
            await asyncio.sleep(period_wall_s)
            for d, c in zip(self.drones, self.clocks, strict=True):
                r = c.mismatch()
                if r is not None:
                    self.speedup_mismatch = (
                        f"--speedup {self.cfg.speedup:g} but vehicle {d.index + 1} (sysid "
                        f"{d.link.state.system_id}) runs at speedup {r:.3g} by its own clock "
                        f"(time_boot_ms): stopped; fly again with --speedup {r:.2g}")
                    d.link.event(self.speedup_mismatch)
                    self.stop_reason = "speedup_mismatch"
                    self.stop.set()
                    return

    async def until_stopped(self, coro) -> bool:
        """Await ``coro`` unless the stop comes first (then it is cancelled: False)."""
        task = asyncio.ensure_future(coro)
        waiter = asyncio.ensure_future(self.stop.wait())
        try:
            await asyncio.wait([task, waiter], return_when=asyncio.FIRST_COMPLETED)
        finally:
            waiter.cancel()
        if task.done():
            task.result()
            return True
        task.cancel()
        with contextlib.suppress(CancelledError):
            await task
        return False

    async def _sleep_until(self, t_s: float) -> None:
        waiter = asyncio.ensure_future(self.stop.wait())
        try:
            await asyncio.wait([waiter, asyncio.ensure_future(self.clock.sleep_until(t_s))],
                               return_when=asyncio.FIRST_COMPLETED)
        finally:
            waiter.cancel()

    async def finish(self) -> None:
        """Pumps off, then RTL/LAND for every drone in the air; links closed (never raises)."""
        async def end(d: Drone) -> None:
            if d.action is not None and not d.action.done():
                d.action.cancel()
            await d.stop_pump(5.0 / self.cfg.speedup)
            mark = len(d.link.events)
            try:
                if d.link.state.armed:
                    await d.link.finish(self.cfg.at_end)  # a refused pump-off is an event there
                else:
                    try:
                        await d.link.set_spray(0.0)
                    except LinkError as exc:
                        d.link.event(f"pump off not confirmed at the stop: {exc}")
            except Exception as exc:  # noqa: BLE001 (the stop must go on)
                d.note(f"stop: {exc}")
            refused = [w for _, w in d.link.events[mark:] if w.startswith("pump off not confirmed")]
            if refused and (d.ready or d.link.state.spray_rate > 0 or d._unsure):  # it may spray
                d.note(f"stop: {refused[0]}")
                self.pump_off_refused.append(d.index)

        await asyncio.gather(*(asyncio.wait_for(end(d), 10.0 + 10.0 / self.cfg.speedup)
                               for d in self.drones), return_exceptions=True)
        for d in self.drones:
            await d.link.close()
        if self._gcs is not None:
            with contextlib.suppress(Exception):
                await self._gcs.close()

    def summary(self) -> dict[str, Any]:
        lags = np.array(self.lags or [0.0])
        return {
            "mission": str(self.mission.name),
            "duration_s": self.duration_s,
            "t_end_s": self.t,
            "stopped_by": self.stop_reason or "stop",
            "period_s": self.period_s,
            "speedup": self.cfg.speedup,
            "ticks": self.run.counts["decisions"],
            "lag_s": {"median": float(np.median(lags)), "p99": float(np.percentile(lags, 99)),
                      "max": float(np.max(lags))},
            "readings": dict(self.validator.counts),
            "readings_received": self.queue.received,
            "queue_overflow": self.queue.overflow,
            "readings_missed": self.missed,
            "pump_off_refused_at_stop": sorted(self.pump_off_refused),
            "vehicle_speedup": [c.rate() for c in self.clocks],
            "speedup_mismatch": self.speedup_mismatch,
            "t": self.series["t"],
            "total": self.series["total"],
            "amount_estimate": self.series["amount_estimate"],
            "vehicles": [{
                "index": d.index, "sysid": d.link.state.system_id,
                "autopilot": d.link.state.autopilot, "ready": d.ready,
                "payload_left": d.payload, "errors": d.errors,
                "events": [(round(self.clock.at(t), 3), what) for t, what in d.link.events],
            } for d in self.drones],
        }

    def write_figures(self, extra_amounts: Sequence[tuple[str, Sequence, Sequence]] = ()) -> None:
        from cropduster import plots

        m = self.mission
        outs = set(m.run.outputs)
        if "total.png" in outs and self.series["t"]:
            plots.plot_total([("sum of latest readings", self.series["t"], self.series["total"])],
                             self.run.out / "total.png", title=f"{m.name} (flown)",
                             start_t=float(m.control.start_s),
                             amounts=[("estimate", self.series["t"],
                                       self.series["amount_estimate"]), *extra_amounts])
        frames = self._gridded_frames()
        xmin, ymin, xmax, ymax = m.field.polygon.bounds
        extent = (xmin, xmax, ymin, ymax)
        if "snapshots.png" in outs and frames:
            pick = [frames[int(round(k))] for k in np.linspace(0, len(frames) - 1, 6)]
            plots.plot_snapshots(pick, extent, self.run.out / "snapshots.png",
                                 sensors=np.asarray(m.sensors.positions_m).reshape(-1, 2),
                                 field=m.field.polygon, no_spray=tuple(m.field.no_spray))
        if "field.gif" in outs and frames:
            plots.animate_field(frames, extent, self.run.out / "field.gif",
                                field=m.field.polygon, no_spray=tuple(m.field.no_spray))

    def _gridded_frames(self) -> list[tuple]:
        """The planner's density at the recorded frames, on the mission's grid (nearest point:
        what the controller read), with the drones and their goals."""
        from scipy.interpolate import griddata

        from cropduster.scenario import build_grid

        g = build_grid(self.mission)
        xmin, ymin, xmax, ymax = self.mission.field.polygon.bounds
        shape = np.shape(g.x)
        gx, gy = np.meshgrid(np.linspace(xmin, xmax, shape[1]), np.linspace(ymin, ymax, shape[0]))
        out = []
        for t, pts, vals, pos, goals in self.frames:
            if len(vals) == 0:
                continue
            grid = griddata(pts, vals, (gx, gy), method="nearest")
            out.append((t, np.maximum(grid, 0.0), pos, goals))
        return out


async def fly(cfg: ServiceConfig, *, ready: Callable[[Service], None] | None = None) -> Service:
    """Run the service to the end (duration or a signal): see the module doc."""
    cfg.check_spellings()  # a bad --vehicle / --gcs-out now, not once the others connected
    svc = Service(cfg)
    loop = asyncio.get_running_loop()
    for sig in (signal.SIGINT, signal.SIGTERM):
        with contextlib.suppress(NotImplementedError, RuntimeError):
            loop.add_signal_handler(sig, svc.stop.set)
    try:
        print(f"cropduster fly: connecting to {len(cfg.vehicles)} vehicles "
              f"(--connect-timeout {cfg.connect_timeout_s:g} s)", flush=True)
        if not await svc.until_stopped(svc.connect()):
            svc.stop_reason = "signal during connect"
            return svc
        await svc.open_gcs()
        svc.clock = MissionClock(cfg.speedup)  # mission time 0: every vehicle answered
        if cfg.sensors is not None:  # after the clock: every arrival is stamped on it
            svc._closers.append(await open_sensors(cfg.sensors, svc.queue))
        pumps = [loop.create_task(d.pump()) for d in svc.drones]
        pumps += [loop.create_task(d.watchdog(0.1 / cfg.speedup, svc.spray_gate)) for d in svc.drones]
        pumps.append(loop.create_task(svc.watch_clocks()))
        for d in svc.drones:
            d.start(d.takeoff(True), "take-off")
        if ready is not None:
            ready(svc)
        try:
            await svc.run_loop()
        finally:
            for p in pumps:
                p.cancel()
            await svc.finish()
    finally:
        for c in svc._closers:
            with contextlib.suppress(Exception):
                c()
        with contextlib.suppress(Exception):
            svc.run.summary(svc.summary())
        svc.run.close()
    return svc
