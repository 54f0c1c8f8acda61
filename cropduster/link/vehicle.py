"""The one async vehicle interface the planner flies, whatever the autopilot.

Positions at this interface are local ENU metres of the field (x east, y north, ``alt_m`` up
relative to home) and velocities m/s; conversion to and from WGS84 / NED happens only through
``cropduster.geo``. Durations in a ``LinkConfig`` are *vehicle* seconds: with a simulated
vehicle running ``speedup`` times faster than the wall, each becomes ``s / speedup`` wall seconds.
Pump fractions are quantised here, once (``spray_level``): the level a link sends and
acknowledges is the one the planner compares against.

Backends: ``ardupilot.ArduPilotLink`` (pymavlink-level MAVLink, GUIDED) and ``px4.Px4Link``
(MAVSDK, OFFBOARD); ``connect.open_vehicle`` picks one from the vehicle's HEARTBEAT autopilot field.
"""

from __future__ import annotations

import abc
import asyncio
import contextlib
import logging
import math
import time
from collections.abc import Callable, Coroutine
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from cropduster.choices import AtEnd, Autopilot, LinkLossAction, PumpMethod, values
from cropduster.errors import LinkError
from cropduster.geo import GeoOrigin
from cropduster.record.calibration import FlowCalibration

log = logging.getLogger(__name__)

RATE_STEP = 0.01  # pump fractions are sent in steps of 1 % (PWM resolution is ~0.1 %)
FrameListener = Callable[[bytes], None]


def _finite(name: str, v: float) -> float:
    """``v`` as a float, or a ValueError naming ``name`` when it is not a finite number."""
    if not isinstance(v, int | float) or not math.isfinite(v):
        raise ValueError(f"{name} = {v!r}: must be a finite number")
    return float(v)


def check_spray_rate(rate: float) -> float:
    """A pump rate in [0, 1] as the level the link sends (``spray_level``), or a ValueError
    naming the value: every backend's ``set_spray`` starts here, so a level is quantised once."""
    if not (isinstance(rate, int | float) and math.isfinite(rate) and 0.0 <= rate <= 1.0):
        raise ValueError(f"spray rate = {rate!r}: must be in [0, 1]")
    return spray_level(float(rate))


def spray_level(fraction: float) -> float:
    """The pump level a link sends for a wanted ``fraction``: clipped to [0, 1] in steps of
    RATE_STEP, so a wanted rate that moves by less than a step sends no new command."""
    return float(min(max(round(fraction / RATE_STEP) * RATE_STEP, 0.0), 1.0))


def check_altitude(alt_m: float) -> float:
    """A positive finite altitude (m), or a ValueError naming the value."""
    if not (isinstance(alt_m, int | float) and math.isfinite(alt_m) and alt_m > 0):
        raise ValueError(f"alt_m = {alt_m!r}: must be a positive altitude")
    return float(alt_m)


def check_at_end(at_end: str) -> AtEnd:
    """``run.at_end`` as its choice, or a ValueError naming the value."""
    if at_end not in values(AtEnd):
        raise ValueError(f"at_end = {at_end!r}: must be one of {values(AtEnd)}")
    return AtEnd(at_end)


def check_setpoint(sp: object) -> Setpoint:
    """``sp`` itself when it is a Setpoint, else a TypeError naming it."""
    if not isinstance(sp, Setpoint):
        raise TypeError(f"setpoint = {sp!r}: must be a Setpoint")
    return sp


# vehicles.link_loss_action -> ArduPilot's FS_GCS_ENABLE (None: the failsafe left off)
LINK_LOSS_ACTIONS: dict[LinkLossAction, int | None] = {
    LinkLossAction.LAND: 5,
    LinkLossAction.BRAKE: 7,
    LinkLossAction.RTL: 1,
    LinkLossAction.OFF: None,
}


@dataclass(frozen=True)
class LinkConfig:
    """How to reach and fly one vehicle. Times are vehicle seconds, distances metres."""

    connection: str
    origin: GeoOrigin | None = None  # field origin; None: the vehicle's home becomes the origin
    autopilot: Autopilot = Autopilot.AUTO  # auto (from HEARTBEAT), ardupilot, px4
    system_id: int = 255  # ours: must match the vehicle's SYSID_MYGCS for its GCS failsafe
    component_id: int = 190  # MAV_COMP_ID_MISSIONPLANNER
    target_system: int | None = None  # None: the first autopilot heard
    signing_key: bytes | None = None
    speedup: float = 1.0  # vehicle seconds per wall second (SITL --speedup, emulator --speedup)
    heartbeat_s: float = 1.0
    stream_hz: float = 5.0  # telemetry rate requested for each message the link needs
    setpoint_hz: float = 4.0  # position+velocity setpoint rate (see bench/setpoint_rate.py)
    pump_servo: int = 9  # ArduPilot output driven by DO_SET_SERVO (vehicles.pump_servo)
    # the pump's flow calibration (vehicles.flow_calibration): a level is that share of its
    # highest flow, sent as the PWM that gives it; None: linear between SERVOn_MIN and MAX
    pump_calibration: FlowCalibration | None = None
    pump_actuator: int = 1  # PX4 DO_SET_ACTUATOR index
    # servo (DO_SET_SERVO, PWM by rate) or sprayer (DO_SPRAYER, the rate as SPRAY_PUMP_MIN %
    # with SPRAY_PUMP_RATE 0: AC_Sprayer, stops when slow)
    spray_method: PumpMethod = PumpMethod.SERVO
    # the ArduPilot GCS failsafe prepare() sets: land, brake, rtl (off: left as it is)
    link_loss_action: LinkLossAction = LinkLossAction.OFF
    gcs_failsafe_timeout_s: float = 5.0  # its FS_GCS_TIMEOUT (vehicle seconds)
    connect_timeout_s: float = 30.0
    ekf_timeout_s: float = 120.0  # SITL needs ~41 s after the first client connects
    command_timeout_s: float = 1.5  # per attempt, for a COMMAND_ACK
    command_attempts: int = 3
    arm_attempts: int = 10  # arming refusals ("PreArm: ...") are retried this often
    arm_retry_s: float = 2.0
    takeoff_timeout_s: float = 60.0
    takeoff_fraction: float = 0.8  # no setpoint until the climb passes this share of the altitude
    link_timeout_s: float = 2.0  # no telemetry this long: the link counts as lost
    watchdog_s: float = 5.0  # window of the progress watchdog
    watchdog_min_progress_m: float = 1.0  # progress toward the target required per window
    arrive_radius_m: float = 1.5  # nearer than this to its target, a drone needs no progress
    tlog: Path | None = None  # .tlog of both directions (ArduPilot backend); "{sysid}" in the
    # name is replaced by the vehicle's system id once known, e.g. run/vehicle-{sysid}.tlog

    def __post_init__(self) -> None:
        if self.autopilot not in values(Autopilot):
            raise ValueError(f"autopilot = {self.autopilot!r}: must be one of {values(Autopilot)}")
        if self.spray_method not in values(PumpMethod):
            raise ValueError(f"spray_method = {self.spray_method!r}: must be 'servo' or 'sprayer'")
        if self.link_loss_action not in values(LinkLossAction):
            raise ValueError(
                f"link_loss_action = {self.link_loss_action!r}: must be one of {values(LinkLossAction)}"
            )
        # the strings of a mission or a CLI flag become their choices
        object.__setattr__(self, "autopilot", Autopilot(self.autopilot))
        object.__setattr__(self, "spray_method", PumpMethod(self.spray_method))
        object.__setattr__(self, "link_loss_action", LinkLossAction(self.link_loss_action))
        for name in ("system_id", "component_id"):
            v = getattr(self, name)
            if not (isinstance(v, int) and 1 <= v <= 255):
                raise ValueError(f"{name} = {v!r}: must be an integer in 1..255")
        if self.signing_key is not None and len(self.signing_key) != 32:
            raise ValueError(f"signing_key: must be 32 bytes, got {len(self.signing_key)}")
        if not (isinstance(self.pump_servo, int) and 1 <= self.pump_servo <= 16):
            raise ValueError(f"pump_servo = {self.pump_servo!r}: must be an output number 1..16")
        for name in (
            "speedup",
            "heartbeat_s",
            "stream_hz",
            "setpoint_hz",
            "connect_timeout_s",
            "ekf_timeout_s",
            "command_timeout_s",
            "arm_retry_s",
            "takeoff_timeout_s",
            "link_timeout_s",
            "watchdog_s",
            "arrive_radius_m",
            "gcs_failsafe_timeout_s",
        ):
            v = getattr(self, name)
            if not (isinstance(v, int | float) and math.isfinite(v) and v > 0):
                raise ValueError(f"{name} = {v!r}: must be a positive number")
        if not 0.0 < self.takeoff_fraction <= 1.0:
            raise ValueError(f"takeoff_fraction = {self.takeoff_fraction!r}: must be in (0, 1]")

    def wall(self, vehicle_s: float) -> float:
        """Vehicle seconds -> wall seconds."""
        return vehicle_s / self.speedup


@dataclass(frozen=True)
class Setpoint:
    """A target in the field frame: position (m, ``alt_m`` above home) and velocity (m/s, ENU)
    that the virtual vehicle has there; the velocity is the autopilot's feed-forward."""

    x_m: float
    y_m: float
    alt_m: float
    vx_m_s: float = 0.0
    vy_m_s: float = 0.0
    vz_m_s: float = 0.0

    def __post_init__(self) -> None:
        for name in ("x_m", "y_m", "alt_m", "vx_m_s", "vy_m_s", "vz_m_s"):
            _finite(f"setpoint.{name}", getattr(self, name))

    @property
    def position(self) -> tuple[float, float, float]:
        """(x_m, y_m, alt_m)."""
        return self.x_m, self.y_m, self.alt_m


@dataclass
class VehicleState:
    """What the link knows of its vehicle (field ENU metres; None until first reported)."""

    system_id: int | None = None
    autopilot: str = ""
    mode: str = ""
    custom_mode: int | None = None
    armed: bool = False
    ekf_ok: bool = False
    x_m: float | None = None
    y_m: float | None = None
    alt_m: float | None = None
    vx_m_s: float = 0.0
    vy_m_s: float = 0.0
    vz_m_s: float = 0.0
    battery_pct: float | None = None
    wind_m_s: tuple[float, float] | None = None  # its WIND estimate (m/s, x east / y north)
    spray_rate: float = 0.0  # last pump rate the vehicle acknowledged (0..1)
    pump_output: int | None = None  # the pump output as the vehicle reports it (PWM µs / -1..1)
    pump_reports: int = 0  # reports of the pump output heard (SERVO_OUTPUT_RAW)
    progress_ok: bool = True  # the progress watchdog's verdict
    last_telemetry_wall: float | None = None  # time.monotonic() of the last message from it
    texts: list[str] = field(default_factory=list)  # STATUSTEXTs, oldest first (bounded)
    rejected_signature: int = 0  # frames that failed the MAVLink 2 signature check
    signed_frames: int = 0  # frames that came signed (a signing vehicle, whatever our key)

    @property
    def position(self) -> tuple[float, float, float] | None:
        """(x_m, y_m, alt_m), None until all three were reported."""
        if self.x_m is None or self.y_m is None or self.alt_m is None:
            return None
        return self.x_m, self.y_m, self.alt_m


class VehicleLink(abc.ABC):
    """One vehicle over one link. Call in order: ``connect``, ``prepare``, ``arm_and_takeoff``,
    then ``set_target``/``set_spray`` as often as the controller likes, ``hold`` to stop
    streaming, and ``finish`` (pump off, RTL or LAND); ``close`` always.

    ``frame_listeners`` is the link's raw-frame hook (as MAVProxy's ``mavlink_packet`` for its
    modules): each callable gets every valid frame from the vehicle, as received bytes. A
    backend without raw frames leaves it unfed."""

    # the modes (VehicleState.mode) in which the planner flies the vehicle, and a pre-planned
    # mission's: the only ones its pump may run in (docs/autopilot-notes.md#modes)
    guided_modes: tuple[str, ...] = ("GUIDED",)
    auto_modes: tuple[str, ...] = ("AUTO",)

    def __init__(self, cfg: LinkConfig) -> None:
        self.cfg = cfg
        self.state = VehicleState()
        self.events: list[tuple[float, str]] = []  # (wall monotonic, what) for the run log
        self._tasks: list[asyncio.Task[None]] = []  # the link's background tasks (stopped by close)
        self.flying = False  # the climb is under way: setpoints may be sent
        self.streaming = False  # the latest target is streamed at the setpoint rate
        self.target: Setpoint | None = None
        self.frame_listeners: list[FrameListener] = []

    def event(self, what: str) -> None:
        """Note ``what`` happened now (the run log's events), and log it at INFO."""
        self.events.append((time.monotonic(), what))
        log.info("vehicle %s: %s", self.state.system_id, what)

    def spray_level(self, fraction: float) -> float:
        """The pump level this link sends for ``fraction`` (module ``spray_level``)."""
        return spray_level(fraction)

    def spawn(self, coro: Coroutine[Any, Any, None]) -> None:
        """Run ``coro`` as one of the link's background tasks."""
        self._tasks.append(asyncio.get_running_loop().create_task(coro))

    async def stop_tasks(self) -> None:
        """Cancel the background tasks and wait for each to end."""
        for t in self._tasks:
            t.cancel()
        for t in self._tasks:
            with contextlib.suppress(asyncio.CancelledError, Exception):
                await t
        self._tasks.clear()

    @property
    def write_error(self) -> str:
        """Why the link's .tlog can no longer be written (a full disk), "" while it can."""
        return ""

    def home_m(self) -> tuple[float, float] | None:
        """The vehicle's home in field metres (x east, y north), None while unknown."""
        return None

    def spray_block(self, min_alt_m: float, *, auto: bool = False) -> str:
        """Why the vehicle's own state (its HEARTBEAT and position) forbids the pump, "" if it
        allows it: armed, in a guided mode (or AUTO with ``auto``, a pre-planned mission), its
        climb under way, and higher than ``min_alt_m`` over home. RTL, LAND and a drone on the
        ground never spray."""
        s = self.state
        if not s.armed:
            return "disarmed"
        if s.mode not in self.guided_modes + (self.auto_modes if auto else ()):
            return "not_guided"
        if not (self.flying or auto):
            return "not_airborne"
        if s.alt_m is None or not s.alt_m > min_alt_m:
            return "below_min_spray_alt"
        return ""

    @property
    def under_control(self) -> bool:
        """Flown by the planner now: armed, in a guided mode and past its take-off (a failsafe
        RTL or LAND, a landing or a disarm takes it out)."""
        return self.state.armed and self.flying and self.state.mode in self.guided_modes

    def link_age_s(self) -> float:
        """Vehicle seconds since the last telemetry (inf before any): a controller cuts the spray
        when this exceeds its link timeout."""
        t = self.state.last_telemetry_wall
        return math.inf if t is None else (time.monotonic() - t) * self.cfg.speedup

    @property
    def link_ok(self) -> bool:
        """Telemetry heard within ``link_timeout_s`` vehicle seconds."""
        return self.link_age_s() <= self.cfg.link_timeout_s

    def recent_texts(self, n: int = 5) -> str:
        """The vehicle's last STATUSTEXTs, for error messages."""
        t = self.state.texts[-n:]
        return f" (vehicle said: {' | '.join(t)})" if t else ""

    async def wait_state(self, pred: Callable[[], bool], timeout_s: float, what: str) -> None:
        """Until ``pred()`` holds; LinkError naming ``what`` after ``timeout_s`` vehicle s."""
        end = time.monotonic() + self.cfg.wall(timeout_s)
        while not pred():
            if time.monotonic() > end:
                raise LinkError(
                    f"vehicle {self.state.system_id}: timed out after {timeout_s:g} s "
                    f"waiting for {what}{self.recent_texts()}"
                )
            await asyncio.sleep(min(0.05, self.cfg.wall(0.1)))

    @abc.abstractmethod
    async def connect(self) -> None:
        """Open the link and wait for the vehicle's HEARTBEAT (LinkError on failure)."""

    @abc.abstractmethod
    async def prepare(self) -> None:
        """Telemetry streams, parameters the link needs, and a usable position estimate."""

    @abc.abstractmethod
    async def arm_and_takeoff(self, alt_m: float) -> None:
        """Arm, take off to ``alt_m`` above home; returns once the climb is under way."""

    @abc.abstractmethod
    def set_target(self, sp: Setpoint) -> None:
        """The latest target; streamed by the link at its setpoint rate."""

    async def hold(self, sp: Setpoint | None = None) -> None:
        """Stop streaming and hold ``sp`` (default: the last target) with a position-only target
        (nothing to hold before the climb is under way)."""
        sp = sp if sp is not None else self.target
        self.streaming = False
        if sp is None or not self.flying:
            return
        self.target = Setpoint(sp.x_m, sp.y_m, sp.alt_m)
        await self._hold_at(self.target)

    @abc.abstractmethod
    async def _hold_at(self, sp: Setpoint) -> None:
        """Send the position-only target ``sp`` the vehicle holds (``hold`` decided to)."""

    @abc.abstractmethod
    async def set_spray(self, rate: float) -> None:
        """Pump rate 0..1 (0 = off); returns once the vehicle acknowledged it."""

    async def finish(self, at_end: str = AtEnd.RTL) -> None:
        """Pump off first (a refusal is logged, not raised: the vehicle must still come home),
        then RTL or LAND (``run.at_end``)."""
        at_end = check_at_end(at_end)
        self.streaming = False
        try:
            await self.set_spray(0.0)  # before RTL/LAND: ArduPilot's sprayer would keep going
        except LinkError as exc:
            self.event(f"pump off not confirmed before {at_end.upper()}: {exc}")
            log.error("%s", exc)
        await self._end_flight(at_end)
        self.flying = False

    @abc.abstractmethod
    async def _end_flight(self, at_end: str) -> None:
        """Command RTL (``at_end == "rtl"``) or LAND; the pump is already off."""

    @abc.abstractmethod
    async def close(self) -> None:
        """Stop the link's tasks and close the connection (never raises)."""
