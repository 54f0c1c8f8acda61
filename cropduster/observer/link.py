"""One observer connection to a vehicle: a second MAVLink link (SITL's SERIAL1 port, a radio's
second output) that only listens, apart from asking for its streams and pump parameters.

It sends no HEARTBEAT, so the vehicle never mistakes it for its ground station (the GCS
failsafe keeps watching the planner's link), and it speaks as system OBSERVER_SYSID. It asks
for GLOBAL_POSITION_INT and SERVO_OUTPUT_RAW by SET_MESSAGE_INTERVAL and reads
SERVOn_FUNCTION / MIN / MAX of the pump output by PARAM_REQUEST_READ (PX4: PWM_MAIN_FUNCn /
MINn / MAXn, docs/autopilot-notes.md#px4-payload). Decoded messages go to ``on_message``.
"""

from __future__ import annotations

import asyncio
import contextlib
import struct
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
PX4_ACTUATOR_SET = range(301, 307)  # PWM_MAIN_FUNCn "Peripheral via Actuator Set 1..6"
PX4_SIM_PWM = (1000.0, 2000.0)  # PX4 SITL's pwm_out_sim range: it has no PWM_MAIN_MINn / MAXn
RELEASE = {0: "-dev", 64: "-alpha", 128: "-beta", 192: "-rc", 255: ""}  # FIRMWARE_VERSION_TYPE


def version_text(flight_sw_version: int) -> str:
    """AUTOPILOT_VERSION.flight_sw_version (major, minor, patch, release type bytes) as text."""
    v = flight_sw_version
    kind = v & 0xFF
    tail = RELEASE.get(kind, f"-{kind}")
    return f"{v >> 24 & 0xFF}.{v >> 16 & 0xFF}.{v >> 8 & 0xFF}{tail}"


def param_number(value: float, param_type: int, bytewise: bool) -> float:
    """A PARAM_VALUE's number; with ``bytewise`` (PX4) an integer type's bits are the float's
    bits (docs/autopilot-notes.md#px4-links), else the float is the value (ArduPilot)."""
    if bytewise and param_type in (M.MAV_PARAM_TYPE_INT32, M.MAV_PARAM_TYPE_UINT32):
        return float(struct.unpack("<i", struct.pack("<f", value))[0])
    return value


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
        while not self._heartbeat.is_set():
            if self.endpoint.kind == "udpout":  # the far end learns our address from a datagram:
                self._request_streams()  # again until it answers (it may not be up yet)
            left = end - loop.time()
            if left <= 0:
                raise LinkError(f"--observe {self.conn}: no autopilot HEARTBEAT within {timeout_s:g} s")
            with contextlib.suppress(TimeoutError):
                await asyncio.wait_for(self._heartbeat.wait(), min(left, CONNECT_RETRY_S * 2))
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
                px4 = self.autopilot == M.MAV_AUTOPILOT_PX4
                self.params[name] = param_number(float(msg.param_value), int(msg.param_type), px4)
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

    def pump_names(self, channel: int) -> list[str]:
        """The pump output's function, min and max parameter names on this autopilot."""
        if self.autopilot == M.MAV_AUTOPILOT_PX4:
            return [f"PWM_MAIN_{k}{channel}" for k in ("FUNC", "MIN", "MAX")]
        return [f"SERVO{channel}_{k}" for k in ("FUNCTION", "MIN", "MAX")]

    async def read_pump(self, channel: int, timeout_s: float) -> PumpRange:
        """The pump output's function / MIN / MAX (SERVOn_*, PX4: PWM_MAIN_*n) of output
        ``channel``; a LinkError when the vehicle has no such parameters or the output has no
        function (nothing drives it). PX4 SITL's simulated outputs have no MIN / MAX
        parameters: their fixed range PX4_SIM_PWM then."""
        px4 = self.autopilot == M.MAV_AUTOPILOT_PX4
        names = self.pump_names(channel)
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
            if px4 and names[0] in self.params:
                break  # PX4 does not answer a parameter it lacks: MIN / MAX may not exist
        if px4 and names[0] in self.params:
            for n, v in zip(names[1:], PX4_SIM_PWM, strict=True):
                self.params.setdefault(n, v)
        missing = [n for n in names if n not in self.params]
        where = f"--observe {self.conn} (sysid {self.sysid})"
        if missing:
            raise LinkError(
                f"{where}: no pump output configured: {', '.join(missing)} not on "
                f"the vehicle (vehicles.pump_servo = {channel})"
            )
        fn, lo, hi = (self.params[n] for n in names)
        if int(fn) == 0 or (px4 and int(fn) not in PX4_ACTUATOR_SET):
            give = "301 Peripheral via Actuator Set 1" if px4 else "22 SprayerPump"
            raise LinkError(
                f"{where}: no pump output configured: {names[0]} = {int(fn)} (vehicles."
                f"pump_servo = {channel}; give the output the pump's function, e.g. {give})"
            )
        if hi <= lo:
            raise LinkError(f"{where}: pump output range {names[1]} = {lo:g} .. {names[2]} = {hi:g} is empty")
        return PumpRange(channel, lo, hi, int(fn))

    async def close(self) -> None:
        """Close the transport."""
        if self.transport is not None:
            await self.transport.close()
