"""The on-board pump guard for a team (cropduster/onboard, docs/reference.md#link-loss): before
the mission clock starts, every ArduPilot vehicle is prepared (`prepare_guard`: script upload by
MAVLink FTP, SCR_ENABLE, reboot, CDG_* parameters) unless its guard already runs the mission's
configuration; a vehicle whose guard does not end up running is refused by name (a LinkError),
unless the guard is switched off (`fly --no-guard`: one warning per vehicle). During the flight
the guard's reports are kept per vehicle (`GuardWatch`): each report of the pump forced off while
the planner sprays is counted, and logged when the set of conditions forcing it changes (once per
episode, not at the guard's 10 Hz), and when it lets go the pump's level is sent again (an output
without a function stays at the off PWM after an override lapses, measured on ArduCopter 4.7).

The guard's CDG_TIMEOUT is 1.5 s of vehicle time, at least GUARD_MIN_WALL_S of wall time at the
speedup (the planner's heartbeats keep wall time: at 10x a 0.15 s stall of a busy planner would
otherwise trip it on a healthy link).
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import math
from collections.abc import Iterable

from cropduster.config import Mission
from cropduster.errors import LinkError
from cropduster.geo import GeoOrigin
from cropduster.link.ardupilot import ArduPilotLink
from cropduster.link.codec import mavlink as M
from cropduster.link.codec import new_mavlink
from cropduster.link.transport import TcpTransport
from cropduster.link.vehicle import VehicleLink
from cropduster.onboard.config import OVERRIDE_S, GuardConfig, GuardConfigError, mission_guard_config
from cropduster.onboard.ftp import FtpChannel
from cropduster.onboard.monitor import GuardMonitor
from cropduster.onboard.prepare import GuardError, PrepareResult, prepare_guard

__all__ = ["GUARD_MIN_WALL_S", "GuardWatch", "guard_timeout_s", "prepare_link", "prepare_team"]

log = logging.getLogger(__name__)

GUARD_TIMEOUT_S = 1.5  # CDG_TIMEOUT, vehicle seconds
GUARD_MIN_WALL_S = 0.5  # ... and at least this much wall time
NO_GUARD_WARNING = (
    "{name}: flying without the on-board pump guard (--no-guard): a two-way link cut or a "
    "planner that dies leaves a DO_SET_SERVO pump running (docs/reference.md#link-loss)"
)
# MAVLink 2 message ids the watch decodes from the link's frames (the rest is skipped unparsed)
_WATCHED = {
    M.MAVLINK_MSG_ID_STATUSTEXT,
    M.MAVLINK_MSG_ID_NAMED_VALUE_FLOAT,
    M.MAVLINK_MSG_ID_FILE_TRANSFER_PROTOCOL,
}


def guard_timeout_s(speedup: float) -> float:
    """CDG_TIMEOUT for a run at ``speedup``: GUARD_TIMEOUT_S, at least GUARD_MIN_WALL_S of wall."""
    return max(GUARD_TIMEOUT_S, GUARD_MIN_WALL_S * float(speedup))


def _msg_id(frame: bytes) -> int | None:
    """The message id of a raw MAVLink frame (v2: bytes 7-9; v1: byte 5)."""
    if len(frame) >= 10 and frame[0] == 0xFD:
        return frame[7] | frame[8] << 8 | frame[9] << 16
    if len(frame) >= 6 and frame[0] == 0xFE:
        return frame[5]
    return None


class GuardWatch:
    """A `GuardVehicle` (cropduster.onboard.prepare) over one ArduPilotLink, and the watch of
    its guard through the flight: FTP requests go out through the link, the link's frames feed
    the FTP inbox and the `GuardMonitor`."""

    def __init__(self, link: ArduPilotLink, name: str) -> None:
        self.link = link
        self.name = name
        self.monitor = GuardMonitor()
        self.ftp: FtpChannel = self  # the FtpChannel is this object (send / receive below)
        self.inbox: asyncio.Queue[bytes] = asyncio.Queue()
        self.decoder = new_mavlink(link.cfg.system_id, link.cfg.component_id)
        self.forced = 0  # reports of the pump forced off while the planner sprayed
        self.forced_conditions: set[str] = set()
        self.resends = 0  # pump levels sent again after the guard let go
        self._held = False
        self._told = ""  # the conditions of the forced-off episode last logged ("" after a release)
        self._resend: asyncio.Task[None] | None = None
        link.frame_listeners.append(self.frame)

    # ---- frames in
    def frame(self, data: bytes) -> None:
        """A raw frame from the link: the guard's texts and values, FTP replies for us."""
        if _msg_id(data) not in _WATCHED:
            return
        for m in self.decoder.parse_buffer(data) or ():
            if m.get_srcSystem() != self.link.target_system:
                continue
            kind = m.get_type()
            if kind == "FILE_TRANSFER_PROTOCOL":
                if m.target_system == self.link.cfg.system_id:
                    self.inbox.put_nowait(bytes(m.payload))
            elif kind == "STATUSTEXT":
                self.monitor.on_statustext(m.text)
            elif kind == "NAMED_VALUE_FLOAT":
                self.monitor.on_named_float(m.name, m.value)
                if m.name == "CDG_OK":
                    self._report(int(m.value))

    def _report(self, bits: int) -> None:
        """A CDG_OK report: count a forced-off while spraying; after a release, resend."""
        spraying = (self.link.state.spray_rate or 0.0) > 0.0
        if bits and spraying and self.link.flying:
            self.forced += 1
            names = ",".join(self.monitor.conditions())
            self.forced_conditions.update(names.split(","))
            if names != self._told:
                log.warning("%s: the pump guard forces the pump off while spraying: %s", self.name, names)
                self._told = names
        elif not bits:
            self._told = ""
        if self._held and not bits and spraying and self.link.cfg.spray_method == "servo":
            if self._resend is None or self._resend.done():
                self._resend = asyncio.ensure_future(self._send_level_again())
        self._held = bool(bits)

    async def _send_level_again(self) -> None:
        """The planner's pump level once more, after the guard's last override has lapsed
        (DO_SET_SERVO is ignored while it holds, and the release is reported in the run that
        stops renewing it)."""
        await asyncio.sleep(self.link.cfg.wall(1.5 * OVERRIDE_S))
        if self._held or not (self.link.state.spray_rate or 0.0) > 0.0:
            return
        with contextlib.suppress(LinkError, ValueError):
            await self.link.set_spray(float(self.link.state.spray_rate))
            self.resends += 1

    # ---- FtpChannel
    def send(self, payload: bytes) -> None:
        """One FTP payload to the vehicle."""
        link = self.link
        ts, tc = link.target_system, link.target_component
        link.send(M.MAVLink_file_transfer_protocol_message(0, ts, tc, list(payload)))

    async def receive(self, timeout_s: float) -> bytes | None:
        """The next FTP payload for us; None after ``timeout_s``."""
        try:
            return await asyncio.wait_for(self.inbox.get(), timeout_s)
        except TimeoutError:
            return None

    # ---- GuardVehicle
    def is_armed(self) -> bool:
        """Armed, by the last HEARTBEAT."""
        return bool(self.link.state.armed)

    async def get_param(self, name: str) -> float | None:
        """A parameter's value; None when the vehicle does not answer for it."""
        try:
            return await self.link.get_param(name)
        except LinkError:
            return None

    async def set_param(self, name: str, value: float) -> None:
        """PARAM_SET, confirmed by its PARAM_VALUE."""
        await self.link.set_param(name, value)

    async def reboot(self) -> None:
        """MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN; back once a HEARTBEAT comes and the guard reports
        (SITL restarts its process: a dropped TCP connection is opened again)."""
        link = self.link
        result = await link.command(M.MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN, 1)
        if result != M.MAV_RESULT_ACCEPTED:
            raise GuardError(f"{self.name}: reboot refused ({result})")
        link.event("rebooted to load the pump guard")
        await asyncio.sleep(link.cfg.wall(1.0))
        t = link.transport
        if isinstance(t, TcpTransport) and t.closed:
            for _ in range(30):
                try:
                    await t.open()
                    t.closed = False
                    break
                except LinkError:
                    await asyncio.sleep(1.0)
        hb = await link.wait_message(lambda m: getattr(m, "get_type", str)() == "HEARTBEAT", 30.0)
        if hb is None:
            raise GuardError(f"{self.name}: no HEARTBEAT after the reboot")
        for _ in range(int(link.cfg.wall(5.0) / 0.05) + 1):  # the guard's first report
            if self.monitor.alive():
                break
            await asyncio.sleep(0.05)


async def prepare_link(
    link: ArduPilotLink, mission: Mission, name: str, speedup: float
) -> tuple[GuardWatch, GuardConfig, PrepareResult]:
    """Prepare one vehicle's guard for ``mission``; GuardError (one line naming it) if it does
    not end up running the mission's configuration."""
    watch = GuardWatch(link, name)
    n = int(mission.vehicles.pump_servo)
    pwm_off = await watch.get_param(f"SERVO{n}_MIN")
    if pwm_off is None or not math.isfinite(pwm_off):
        if link.state.signed_frames and link.cfg.signing_key is None:  # it ignores what we send
            raise GuardError(f"{name} signs its frames: give --signing-key (it answers no unsigned request)")
        raise GuardError(f"{name}: SERVO{n}_MIN not answered: the guard's off PWM is unknown")
    origin = link.origin
    if origin is None:  # a mission in local metres: the guard's origin is the vehicle's home
        await link.command(M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_HOME_POSITION)
        await link.wait_state(lambda: link.home is not None, link.cfg.ekf_timeout_s, "HOME_POSITION")
        assert link.home is not None
        origin = GeoOrigin(*link.home)
    try:
        cfg = mission_guard_config(
            mission, origin=origin, pwm_off=int(round(pwm_off)), timeout_s=guard_timeout_s(speedup)
        )
    except GuardConfigError as exc:
        raise GuardError(f"{name}: {exc}") from None
    gcs = link.cfg.system_id
    if await watch.get_param("MAV_GCS_SYSID") not in (None, float(gcs)):
        await watch.set_param("MAV_GCS_SYSID", float(gcs))  # the guard watches our heartbeat
    result = await prepare_guard(watch, cfg, timeout_s=max(5.0, link.cfg.wall(20.0)))
    log.info(
        "%s: pump guard running, cfg %08X (uploaded %s, rebooted %s, configured %s)",
        name,
        cfg.hash,
        result.uploaded,
        result.rebooted,
        result.configured,
    )
    return watch, cfg, result


async def prepare_team(
    links: Iterable[VehicleLink], mission: Mission, speedup: float, *, enabled: bool = True
) -> list[GuardWatch]:
    """Every ArduPilot link's guard prepared, together; a LinkError naming the first vehicle
    whose guard does not run. Without ``enabled``: one warning per vehicle, nothing sent.
    PX4 runs no Lua: its vehicles are named in one warning each."""
    named = [(link, f"vehicle {i + 1}") for i, link in enumerate(links)]
    if not enabled:
        for _, name in named:
            log.warning(NO_GUARD_WARNING.format(name=name))
        return []
    guarded = [(link, name) for link, name in named if isinstance(link, ArduPilotLink)]
    for link, name in named:
        if not isinstance(link, ArduPilotLink):
            log.warning("%s: no on-board pump guard on this autopilot (ArduPilot only)", name)
    results = await asyncio.gather(
        *(prepare_link(link, mission, name, speedup) for link, name in guarded), return_exceptions=True
    )
    for r in results:
        if isinstance(r, BaseException):
            if isinstance(r, GuardError | LinkError):
                raise LinkError(str(r).splitlines()[0]) from None
            raise r
    return [r[0] for r in results if not isinstance(r, BaseException)]
