"""One TCP client of one emulated vehicle: its own MAVLink encoder and parser, streams and
signing; received bytes parsed a slice per loop callback, replies written once per tick."""

from __future__ import annotations

import asyncio
import random
from collections import Counter
from typing import TYPE_CHECKING, Protocol

from cropduster.link.codec import FrameParser, SigningConfig, new_mavlink, setup_signing
from cropduster_sim import framing
from cropduster_sim.channel import Channel
from cropduster_sim.config import EmulatorConfig

if TYPE_CHECKING:
    from cropduster_sim.log import RunLog
    from cropduster_sim.vehicle import Vehicle

RADIO_STATUS_ID = 109
MAX_WRITE_BUFFER = 1 << 20
STALE_PARTIAL_S = 0.25  # wall seconds a partial frame may wait for its remaining bytes
RX_SLICE = 4096  # bytes parsed per loop callback and client (about 1 ms of garbage at worst)


class ChannelHost(Protocol):
    """What a channel needs of its emulator (sim/emulator.py's Emulator)."""

    cfg: EmulatorConfig
    loop: asyncio.AbstractEventLoop
    rng: random.Random
    latency_s: float
    log: RunLog | None
    channels: list[TcpChannel]
    signing_streams: dict[int, dict]

    def retire(self, ch: TcpChannel) -> None: ...
    def record_error(self, where: str, exc: BaseException) -> None: ...


class TcpChannel(Channel, asyncio.Protocol):
    """One TCP client of one vehicle: its own MAVLink encoder/parser, streams and signing."""

    def __init__(self, emu: ChannelHost, vehicle: Vehicle) -> None:
        Channel.__init__(self)
        self.emu = emu
        self.vehicle = vehicle
        self.mav = new_mavlink(vehicle.sysid, 1, file=self)
        if emu.cfg.signing_key is not None:
            setup_signing(
                self.mav, SigningConfig(emu.cfg.signing_key, allow_unsigned_ids=frozenset({RADIO_STATUS_ID}))
            )
            # one replay table per vehicle across its clients (as ArduPilot shares it), so a frame
            # captured on one connection cannot be replayed on another
            self.mav.signing.stream_timestamps = emu.signing_streams.setdefault(vehicle.sysid, {})
        self.parser = FrameParser(self.mav)
        self._encoder = framing.Encoder(self.mav)
        self.transport: asyncio.Transport | None = None
        self.closed = False
        self.counters: Counter = Counter()
        self._rx_count = 0
        self._stale_armed = False
        self._rx = bytearray()  # received, not yet parsed (see data_received)
        self._tx = bytearray()  # frames packed since the last flush (one socket write each)
        self._draining = False
        self._paused = False
        self.tlog = None

    # asyncio.Protocol
    def connection_made(self, transport: asyncio.BaseTransport) -> None:
        self.transport = transport  # type: ignore[assignment]
        if self.emu.log is not None:
            self.tlog = self.emu.log.open_tlog(self.vehicle)
        self.scheduler.request(0, 1.0, self.vehicle.t)  # HEARTBEAT at 1 Hz to every client
        self.vehicle.attach(self)
        self.emu.channels.append(self)

    def connection_lost(self, exc: Exception | None) -> None:
        self.closed = True
        self.emu.retire(self)
        if self.tlog is not None:
            self.tlog.close()
            self.tlog = None
        self.vehicle.detach(self)
        if self in self.emu.channels:
            self.emu.channels.remove(self)

    def data_received(self, data: bytes) -> None:
        """Queue what arrived and parse it RX_SLICE bytes per loop callback: a client flooding
        the socket pauses its own reading, and never holds the shared loop for long."""
        self._rx += data
        if not self._draining:
            self._drain()

    def _drain(self) -> None:
        self._draining = False
        if self.closed:
            return
        chunk = bytes(self._rx[:RX_SLICE])
        del self._rx[:RX_SLICE]
        tr = self.transport
        if self._rx:  # more to parse: come back after the other callbacks, read nothing more
            self._draining = True
            self.emu.loop.call_soon(self._drain)
            if tr is not None and not self._paused:
                self._paused = True
                tr.pause_reading()
        elif self._paused and tr is not None and not tr.is_closing():
            self._paused = False
            tr.resume_reading()
        self._parse(chunk)

    def _parse(self, data: bytes) -> None:
        try:
            msgs = self.parser.feed(data)
        except Exception:  # the parser never raises by design; belt and braces
            self.counters["parser_exception"] += 1
            return
        emu = self.emu
        self._rx_count += 1
        if self.parser.pending and not self._stale_armed:
            self._stale_armed = True
            emu.loop.call_later(STALE_PARTIAL_S, self._check_stale, self._rx_count)
        if emu.latency_s > 0:
            for m in msgs:
                emu.loop.call_later(emu.latency_s, self._deliver, m)
            return
        for m in msgs:
            self._deliver(m)
        self.flush()  # the replies (ACKs, values) in one write

    def _check_stale(self, rx_count: int) -> None:
        """A partial frame with no new bytes for STALE_PARTIAL_S: drop its marker, rescan."""
        self._stale_armed = False
        if self.closed:
            return
        if rx_count == self._rx_count and self.parser.pending:
            for m in self.parser.resync():
                self._deliver(m)
            self.flush()
        if self.parser.pending:
            self._stale_armed = True
            self.emu.loop.call_later(STALE_PARTIAL_S, self._check_stale, self._rx_count)

    def _deliver(self, msg: object) -> None:
        if self.closed:
            return
        if self.tlog is not None:
            self.tlog(msg.get_msgbuf())
        if self.emu.cfg.drop and self.emu.rng.random() < self.emu.cfg.drop:
            self.counters["dropped_in"] += 1
            return
        v = self.vehicle
        try:
            v.handle(msg, self)  # at the vehicle's time of the last tick (< one tick old)
        except Exception as exc:  # a handler bug must not kill the connection; count it
            self.counters["handler_error:" + type(exc).__name__] += 1
            self.emu.record_error("handler", exc)

    # Channel
    def send(self, msg: object) -> None:
        if self.closed or msg is None:
            return
        self._encoder.send(msg)

    def write(self, buf: bytes) -> None:
        """Called by the MAVLink encoder with one packed frame: queued for ``flush`` (the end of
        the tick or of a batch of received messages), so a tick costs one socket write per client."""
        tr = self.transport
        if tr is None or tr.is_closing():
            return
        emu = self.emu
        if emu.cfg.drop and emu.rng.random() < emu.cfg.drop:
            self.counters["dropped_out"] += 1
            return
        if tr.get_write_buffer_size() + len(self._tx) > MAX_WRITE_BUFFER:
            self.counters["overflow"] += 1  # a client that does not read: drop, do not grow
            return
        if self.tlog is not None:
            self.tlog(buf)
        if emu.latency_s > 0:
            emu.loop.call_later(emu.latency_s, self._write_now, bytes(buf))
        else:
            self._tx += buf

    def flush(self) -> None:
        """Write the queued frames (one syscall for all of them)."""
        if self._tx:
            tr = self.transport
            if tr is not None and not tr.is_closing():
                tr.write(bytes(self._tx))
            self._tx.clear()

    def _write_now(self, buf: bytes) -> None:
        tr = self.transport
        if tr is not None and not tr.is_closing():
            tr.write(buf)


def channel_counts(ch: TcpChannel) -> Counter:
    """A client's counters: parse errors, drops and overflows, signature rejections."""
    out: Counter = Counter({"parse:" + k: n for k, n in ch.parser.stats.bad.items()})
    out.update(ch.counters)
    sg = ch.mav.signing
    if sg.secret_key is not None:
        out["signing:badsig"] += sg.badsig_count
        out["signing:reject_unsigned"] += sg.reject_count
    return out
