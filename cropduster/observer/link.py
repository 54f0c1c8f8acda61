"""One observer connection to a vehicle: a second MAVLink link (SITL's SERIAL1 port, a radio's
second output) that only listens, apart from asking for its streams and pump parameters.

It sends no HEARTBEAT, so the vehicle never mistakes it for its ground station (the GCS
failsafe keeps watching the planner's link), and it speaks as system OBSERVER_SYSID. It asks
for GLOBAL_POSITION_INT and SERVO_OUTPUT_RAW by SET_MESSAGE_INTERVAL and reads
SERVOn_FUNCTION / MIN / MAX of the pump output by PARAM_REQUEST_READ
(docs/autopilot-notes.md). Decoded messages go to ``on_message``.
"""

from __future__ import annotations

import asyncio
import time
from collections.abc import Callable

from cropduster.errors import LinkError
from cropduster.link.codec import FrameParser, mavlink, new_mavlink
from cropduster.link.transport import Transport, make_transport, parse_connection
from cropduster.observer.track import PumpRange

__all__ = ["OBSERVER_SYSID", "ObserverLink", "version_text"]

OBSERVER_SYSID, OBSERVER_COMPID = 254, 191  # not a GCS id: the vehicle's failsafes ignore it
M = mavlink
STREAMS = (M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, M.MAVLINK_MSG_ID_SERVO_OUTPUT_RAW)
PARAM_TRIES = 5
CONNECT_RETRY_S = 0.5  # wall seconds between connection attempts
RELEASE = {0: "-dev", 64: "-alpha", 128: "-beta", 192: "-rc", 255: ""}  # FIRMWARE_VERSION_TYPE


def version_text(flight_sw_version: int) -> str:
    """AUTOPILOT_VERSION.flight_sw_version (major, minor, patch, release type bytes) as text."""
    v = flight_sw_version
    kind = v & 0xFF
    tail = RELEASE.get(kind, f"-{kind}")
    return f"{v >> 24 & 0xFF}.{v >> 16 & 0xFF}.{v >> 8 & 0xFF}{tail}"


class ObserverLink:
    """A listening link to one vehicle: ``open()``, then messages arrive at ``on_message``."""

    def __init__(
        self, conn: str, on_message: Callable[[ObserverLink, object, float], None], *, rate_hz: float = 10.0
    ) -> None:
        try:
            self.endpoint = parse_connection(conn)
        except ValueError as exc:
            raise LinkError(f"--observe = {conn!r}: {exc}") from None
        self.conn = conn
        self.on_message = on_message
        self.rate_hz = rate_hz
        self.mav = new_mavlink(OBSERVER_SYSID, OBSERVER_COMPID)
        self.parser = FrameParser(self.mav)
        self.transport: Transport | None = None
        self.sysid: int | None = None
        self.autopilot: int | None = None
        self.params: dict[str, float] = {}
        self.version: str | None = None  # AUTOPILOT_VERSION's flight software, "4.7.0-dev"
        self.last_wall = -1.0
        self._heartbeat = asyncio.Event()
        self._param_seen = asyncio.Event()

    async def open(self, timeout_s: float) -> None:
        """Connect and wait for the vehicle's HEARTBEAT (a LinkError naming --observe if none)."""
        loop = asyncio.get_running_loop()
        end = loop.time() + timeout_s
        while True:  # a SITL opens its second port only once booted: retry until the timeout
            self.transport = make_transport(self.endpoint, self._bytes)
            try:
                await self.transport.open()
                break
            except LinkError as exc:
                if loop.time() + CONNECT_RETRY_S > end:
                    raise LinkError(f"--observe {self.conn}: {exc} (for {timeout_s:g} s)") from None
            await asyncio.sleep(CONNECT_RETRY_S)
        if self.endpoint.kind == "udpout":  # the far end learns our address from a first datagram
            self._request_streams()
        try:
            await asyncio.wait_for(self._heartbeat.wait(), max(1.0, end - loop.time()))
        except TimeoutError:
            raise LinkError(f"--observe {self.conn}: no autopilot HEARTBEAT within {timeout_s:g} s") from None
        self._request_streams()
        self.send(
            M.MAVLink_command_long_message(
                self.sysid or 0,
                0,
                M.MAV_CMD_REQUEST_MESSAGE,
                0,
                M.MAVLINK_MSG_ID_AUTOPILOT_VERSION,
                0,
                0,
                0,
                0,
                0,
                0,
            )
        )

    def _bytes(self, data: bytes) -> None:
        now = time.monotonic()
        for msg in self.parser.feed(data):
            src = msg.get_srcSystem()
            kind = msg.get_msgId()
            if kind == M.MAVLINK_MSG_ID_HEARTBEAT:
                if msg.autopilot == M.MAV_AUTOPILOT_INVALID or msg.type == M.MAV_TYPE_GCS:
                    continue  # a ground station or companion on the same link, not the vehicle
                if self.sysid is None:
                    self.sysid, self.autopilot = src, msg.autopilot
                self._heartbeat.set()
            if self.sysid is None or src != self.sysid:
                continue
            if kind == M.MAVLINK_MSG_ID_PARAM_VALUE:
                name = msg.param_id.rstrip("\0") if isinstance(msg.param_id, str) else ""
                self.params[name] = float(msg.param_value)
                self._param_seen.set()
            if kind == M.MAVLINK_MSG_ID_AUTOPILOT_VERSION:
                self.version = version_text(int(msg.flight_sw_version))
            self.last_wall = now
            self.on_message(self, msg, now)

    def send(self, msg: object) -> None:
        """Encode and send one message to the vehicle (dropped while disconnected)."""
        if self.transport is not None:
            self.transport.send(msg.pack(self.mav))  # type: ignore[attr-defined]

    def _request_streams(self) -> None:
        """SET_MESSAGE_INTERVAL for the observed streams at rate_hz."""
        target = self.sysid or 0
        for mid in STREAMS:
            self.send(
                M.MAVLink_command_long_message(
                    target, 0, M.MAV_CMD_SET_MESSAGE_INTERVAL, 0, mid, 1e6 / self.rate_hz, 0, 0, 0, 0, 0
                )
            )

    async def reconnect(self) -> None:
        """Open the transport again after it closed and ask for the streams (a failure is
        left for the next try)."""
        self.transport = make_transport(self.endpoint, self._bytes)
        try:
            await self.transport.open()
        except LinkError:
            self.transport.closed = True
            return
        self._request_streams()

    def rerequest(self) -> None:
        """Ask for the streams again (after a silence: a radio or vehicle may have restarted)."""
        self._request_streams()

    async def read_pump(self, channel: int, timeout_s: float) -> PumpRange:
        """SERVOn_FUNCTION / MIN / MAX of output ``channel``; a LinkError when the vehicle has
        no such parameters or the output has no function (nothing drives it)."""
        names = [f"SERVO{channel}_{k}" for k in ("FUNCTION", "MIN", "MAX")]
        for _ in range(PARAM_TRIES):
            missing = [n for n in names if n not in self.params]
            if not missing:
                break
            self._param_seen.clear()
            for n in missing:
                self.send(M.MAVLink_param_request_read_message(self.sysid or 0, 0, n.encode(), -1))
            try:
                await asyncio.wait_for(self._param_seen.wait(), timeout_s / PARAM_TRIES)
            except TimeoutError:
                continue
            await asyncio.sleep(0.05)  # the other answers of the batch
        missing = [n for n in names if n not in self.params]
        where = f"--observe {self.conn} (sysid {self.sysid})"
        if missing:
            raise LinkError(
                f"{where}: no pump output configured: {', '.join(missing)} not on "
                f"the vehicle (vehicles.pump_servo = {channel})"
            )
        fn, lo, hi = (self.params[n] for n in names)
        if int(fn) == 0:
            raise LinkError(
                f"{where}: no pump output configured: {names[0]} = 0 (vehicles."
                f"pump_servo = {channel}; give the output the pump's function, "
                "e.g. 22 SprayerPump)"
            )
        if hi <= lo:
            raise LinkError(f"{where}: pump output range {names[1]} = {lo:g} .. {names[2]} = {hi:g} is empty")
        return PumpRange(channel, lo, hi, int(fn))

    async def close(self) -> None:
        """Close the transport."""
        if self.transport is not None:
            await self.transport.close()
