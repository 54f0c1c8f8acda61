"""Sensor ingest for the service: a UDP listener, a TCP line stream, or a CSV file (replay).

Every datagram or line becomes a `Reading` or a `WindReading` (cropduster.sensors.decode, or with
keys configured cropduster.sensors.auth.Verifier.open) or a `Malformed` naming what is wrong; both go into one
bounded queue. A datagram refused before it is queued (a source over its rate share: ``rate``;
``unsigned``, ``forged``, ``replayed``, ``unregistered`` by the verifier) is counted exactly and
logged at a bounded rate (cropduster.sensors.limits), and a sample of them is kept for
readings.csv (cropduster.sensors.limits.RowSampler). A full queue refuses the newest item and
counts it (`overflow`), and hands it to `on_overflow` so the run log still records it. Each item
keeps its own arrival time (the queue's clock, read when its datagram or line arrived), so a
backlog drained late is not late input.
Validation against the mission (ReadingValidator) is the service's, at its tick.

UDP is read in batches (at most RX_BATCH datagrams per loop callback, so the controller's tick
never waits long behind a flood) with ``recvmsg``, and the kernel's own drops on a full socket
buffer are counted from SO_RXQ_OVFL (``kernel_drops``).
A TCP gateway that drops the connection is reconnected, and each drop is logged as a warning.
"""

from __future__ import annotations

import asyncio
import csv
import logging
import math
import re
import socket
import struct
import time
from collections import deque
from collections.abc import Awaitable, Callable, Container, Iterator
from dataclasses import dataclass
from pathlib import Path

from cropduster.errors import ConfigError
from cropduster.sensors import Reading, ReadingError, decode
from cropduster.sensors.auth import AuthError, Verifier
from cropduster.sensors.limits import SAMPLE_BURST, RefusalLog, RowSampler, SourceLimiter
from cropduster.sensors.readings import MAX_DATAGRAM, WindReading, wind_from_cell
from cropduster.validate import real

__all__ = [
    "Malformed",
    "ReadingQueue",
    "Refused",
    "SensorSpec",
    "parse_sensors",
    "open_sensors",
    "read_csv_readings",
]

log = logging.getLogger(__name__)
Closer = Callable[[], Awaitable[None]]


@dataclass(frozen=True)
class Malformed:
    """Input that is not a reading: the raw text (shortened) and the decoder's reason."""

    raw: str
    reason: str


@dataclass(frozen=True)
class Refused:
    """A datagram refused before it was queued: its reason (``rate`` or an auth reason), the
    raw text (shortened) and why."""

    raw: str
    reason: str
    why: str = ""


Item = Reading | WindReading | Malformed
# a datagram's head as the reference encoders write it: {"sensor":ID, -- an id read off it
_HEAD = re.compile(rb'\{"sensor":(\d{1,19}|"[^"\\]{1,64}"),')


def _head_id(raw: bytes) -> int | str | None:
    """The sensor id of a datagram's head (None for a name that is not plain ASCII text)."""
    if raw[:1] == b'"':
        try:
            return raw[1:-1].decode("ascii")
        except UnicodeDecodeError:
            return None
    return int(raw)


def _text(data: bytes | str, n: int = 200) -> str:
    """A datagram's start as text (for a log row)."""
    return data[:n].decode("utf-8", "replace") if isinstance(data, bytes | bytearray) else data[:n]


class ReadingQueue:
    """A bounded FIFO of readings; overflow is refused, counted and reported, never silent.
    With a ``limiter`` each source gets its share; with a ``verifier`` only signed readings pass."""

    def __init__(
        self,
        maxsize: int = 100_000,
        on_overflow: Callable[[Item], None] | None = None,
        clock: Callable[[], float] | None = None,
        *,
        limiter: SourceLimiter | None = None,
        verifier: Verifier | None = None,
    ) -> None:
        self.maxsize = int(maxsize)
        self.overflow = 0
        self.received = 0
        self.on_overflow = on_overflow
        self.clock = clock  # mission clock: each item's arrival (a late drain is not a late arrival)
        self.limiter = limiter
        self.verifier = verifier
        self.registered: Container[object] | None = None  # the registry: others refused unparsed
        self.refusals = RefusalLog()  # refused before queueing, by reason (exact counts)
        self.kernel_drops = 0  # datagrams the kernel dropped on a full socket buffer (SO_RXQ_OVFL)
        self._q: deque[tuple[float | None, Item]] = deque()
        self._samples: deque[tuple[float | None, Refused]] = deque(maxlen=int(SAMPLE_BURST) + 1024)
        self.sampler = RowSampler()  # which refusals get a readings.csv row

    def now(self) -> float | None:
        """The queue's clock now (None without one)."""
        return self.clock() if self.clock is not None else None

    def put(self, item: Item) -> None:
        """Queue ``item`` stamped with its arrival, or refuse it (counted) when full."""
        self.received += 1
        if len(self._q) >= self.maxsize:
            self.overflow += 1
            if self.on_overflow is not None:
                self.on_overflow(item)
            return
        self._q.append((self.now(), item))

    def refuse(self, reason: str, data: bytes | str, why: str = "", now: float | None = None) -> None:
        """Count a datagram refused before queueing; keep it as a sample for readings.csv while
        its reason's sampler allows (cropduster.sensors.limits.RowSampler)."""
        self.received += 1
        self.refusals.add(reason, example=why or None)
        t = self.now() if now is None else now
        if self.sampler.keep(reason, t):
            self._samples.append((t, Refused(_text(data), reason, why)))

    def put_data(self, data: bytes | str, source: object = None, now: float | None = None) -> None:
        """Queue one datagram or line: its Reading, or a Malformed naming why it is not one;
        refused (counted) when its source is over its share (a ``source`` of None, the TCP
        gateway the planner connected to or a replay, has no share), when it names a sensor the
        registry does not hold (read off its head, before it is parsed) or, with keys, when it
        is not authentic. ``now``: the arrival (the queue's clock read once per batch)."""
        if self.limiter is not None and source is not None and not self.limiter.admit(source, now):
            self.refuse("rate", data, now=now)
            return
        if self.registered is not None and isinstance(data, bytes):
            m = _HEAD.match(data)
            sid = None if m is None else _head_id(m.group(1))
            if sid is not None and sid not in self.registered:
                self.refuse("unregistered", data, "not in the mission's sensor registry", now)
                return
        try:
            reading = decode(data) if self.verifier is None else self.verifier.open(data)
        except AuthError as exc:
            self.refuse(exc.kind, data, str(exc))
            return
        except ReadingError as exc:
            self.put(Malformed(_text(data), str(exc)))
            return
        self.put(reading)

    def drain(self) -> list[Item]:
        """Every queued item, oldest first; the queue is empty after."""
        return [item for _, item in self.drain_timed()]

    def drain_timed(self) -> list[tuple[float | None, Item]]:
        """Every queued (arrival time on the queue's clock or None without one, item), oldest
        first; the queue is empty after."""
        out = list(self._q)
        self._q.clear()
        return out

    def drain_refused(self) -> list[tuple[float | None, Refused]]:
        """The sampled refusals kept since the last call (their counts are in `refusals`)."""
        out = list(self._samples)
        self._samples.clear()
        return out

    def __len__(self) -> int:
        return len(self._q)


@dataclass(frozen=True)
class SensorSpec:
    """Where the readings come from (``--sensors``)."""

    kind: str  # udp, tcp, file
    host: str = ""
    port: int = 0
    path: Path | None = None


def parse_sensors(text: str) -> SensorSpec:
    """'udp:HOST:PORT' (listen), 'tcp:HOST:PORT' (connect, one JSON reading per line) or
    'file:PATH' / a .csv path; ConfigError naming the option otherwise."""
    if text.startswith("file:") or text.endswith(".csv"):
        return SensorSpec("file", path=Path(text.removeprefix("file:")))
    parts = text.split(":")
    if (
        len(parts) != 3
        or parts[0] not in ("udp", "tcp")
        or not parts[2].isdigit()
        or not 0 < int(parts[2]) < 65536
        or not parts[1]
    ):
        raise ConfigError("--sensors", text, "expected udp:HOST:PORT, tcp:HOST:PORT or file:PATH")
    return SensorSpec(parts[0], parts[1], int(parts[2]))


RX_BATCH = 256  # datagrams read per loop callback, at most
RX_CPU_SHARE, RX_WINDOW_S = 0.25, 0.1  # reading may use a quarter of each 0.1 s in CPU
RX_BUFFER = 1 << 22  # bytes of socket receive buffer asked for (bursts of a few hundred readings)
SO_RXQ_OVFL = getattr(socket, "SO_RXQ_OVFL", 40)  # Linux: the drop counter as ancillary data
_OVFL_SPACE = socket.CMSG_SPACE(4)


class UdpReader:
    """A UDP socket read in batches from the event loop: each datagram into the queue with its
    source, the kernel's drop counter (SO_RXQ_OVFL) kept in ``queue.kernel_drops``. With a
    ``loop``, reading uses at most RX_CPU_SHARE of each RX_WINDOW_S of wall time in CPU (then it
    pauses to the window's end and the kernel drops what does not fit, counted), so the
    controller's tick never waits behind a flood."""

    def __init__(
        self, sock: socket.socket, queue: ReadingQueue, loop: asyncio.AbstractEventLoop | None = None
    ) -> None:
        self.sock = sock
        self.queue = queue
        self.loop = loop
        self.pauses = 0  # windows in which reading used up its CPU share
        self._window = (time.monotonic(), 0.0)  # (start, CPU seconds used in it)
        try:
            sock.setsockopt(socket.SOL_SOCKET, SO_RXQ_OVFL, 1)
            self.ovfl = True
        except OSError:  # not Linux: drops are not counted
            self.ovfl = False

    def readable(self) -> None:
        """Read up to RX_BATCH datagrams (the rest wait for the next callback)."""
        cpu0 = time.thread_time()
        sock, queue = self.sock, self.queue
        anc = _OVFL_SPACE if self.ovfl else 0
        now = queue.now()
        for _ in range(RX_BATCH):
            try:
                data, ancdata, _, addr = sock.recvmsg(MAX_DATAGRAM + 1, anc)
            except (BlockingIOError, InterruptedError):
                break
            except OSError:  # e.g. ICMP errors reported on the socket: nothing to read
                break
            for level, kind, payload in ancdata:
                if level == socket.SOL_SOCKET and kind == SO_RXQ_OVFL and len(payload) >= 4:
                    queue.kernel_drops = struct.unpack("I", payload[:4])[0]
            queue.put_data(data, addr, now)
        if self.loop is not None:
            self._budget(time.thread_time() - cpu0)

    def _budget(self, used: float) -> None:
        """Pause reading to the window's end once this window's CPU share is used."""
        wall = time.monotonic()
        start, spent = self._window
        if wall - start >= RX_WINDOW_S:
            start, spent = wall, 0.0
        spent += used
        self._window = (start, spent)
        if spent > RX_CPU_SHARE * RX_WINDOW_S and self.loop is not None:
            self.pauses += 1
            fd = self.sock.fileno()
            self.loop.remove_reader(fd)
            self.loop.call_later(max(start + RX_WINDOW_S - wall, 0.0), self._resume, fd)

    def _resume(self, fd: int) -> None:
        """Read again (unless the socket was closed meanwhile)."""
        if self.sock.fileno() == fd and self.loop is not None:
            self.loop.add_reader(fd, self.readable)


async def open_sensors(spec: SensorSpec, queue: ReadingQueue) -> Closer:
    """Start feeding `queue` from a UDP or TCP source; returns its async closer. ConfigError if
    the socket cannot be opened (port taken, nobody listening)."""
    loop = asyncio.get_running_loop()
    if spec.kind == "udp":
        where = f"udp:{spec.host}:{spec.port}"
        try:
            infos = socket.getaddrinfo(spec.host, spec.port, type=socket.SOCK_DGRAM)
            family, _, _, _, addr = infos[0]
            sock = socket.socket(family, socket.SOCK_DGRAM)
        except OSError as exc:
            raise ConfigError("--sensors", where, exc.strerror or str(exc)) from None
        try:
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, RX_BUFFER)
            sock.bind(addr)
            sock.setblocking(False)
        except OSError as exc:
            sock.close()
            raise ConfigError("--sensors", where, exc.strerror or str(exc)) from None
        reader = UdpReader(sock, queue, loop)
        loop.add_reader(sock.fileno(), reader.readable)

        async def close_udp() -> None:
            """Stop reading and close the socket."""
            loop.remove_reader(sock.fileno())
            sock.close()  # a pending resume sees the closed socket and does nothing

        return close_udp
    if spec.kind == "tcp":
        return await _open_tcp(spec, queue)
    raise ConfigError("--sensors", spec.kind, "a file is replayed, not listened to")


TCP_LINE_LIMIT = 1 << 16  # bytes: the decoder refuses a reading this long anyway
TCP_RETRY_S = (0.2, 5.0)  # wall seconds between reconnection attempts: first, at most


async def _open_tcp(spec: SensorSpec, queue: ReadingQueue) -> Closer:
    """A TCP line stream: the first connection must succeed (ConfigError otherwise); a gateway
    that drops the connection later is reconnected (backing off to TCP_RETRY_S[1]), each drop
    logged as a warning; an overlong line becomes a Malformed item and the stream goes on."""
    where = f"tcp:{spec.host}:{spec.port}"
    try:
        conn = await asyncio.open_connection(spec.host, spec.port, limit=TCP_LINE_LIMIT)
    except OSError as exc:
        raise ConfigError("--sensors", where, exc.strerror or str(exc)) from None
    writers: list[asyncio.StreamWriter] = []

    def say(what: str) -> None:
        """A stream event, as a warning."""
        log.warning("cropduster fly: sensors %s: %s", where, what)

    async def lines(conn: tuple[asyncio.StreamReader, asyncio.StreamWriter] | None) -> None:
        """Read the stream, reconnecting after each drop, until cancelled."""
        wait = TCP_RETRY_S[0]
        while True:
            if conn is not None:
                reader, writer = conn
                writers[:] = [writer]
                try:
                    while line := await reader.readline():
                        if line.strip():
                            queue.put_data(line.strip())  # the gateway we chose: no share
                        wait = TCP_RETRY_S[0]
                except ValueError:  # a line over the limit: consumed, reported, the stream goes on
                    queue.put(Malformed("", f"line longer than {TCP_LINE_LIMIT} bytes"))
                    continue
                except OSError as exc:
                    say(f"connection lost ({exc.strerror or exc}); reconnecting")
                else:
                    say("connection closed by the gateway; reconnecting")
                writer.close()
            await asyncio.sleep(wait)
            wait = min(2 * wait, TCP_RETRY_S[1])
            try:
                conn = await asyncio.open_connection(spec.host, spec.port, limit=TCP_LINE_LIMIT)
                say("reconnected")
            except OSError:
                conn = None

    task = asyncio.get_running_loop().create_task(lines(conn))

    async def close() -> None:
        """Stop reading (the task awaited) and close the connection."""
        task.cancel()
        await asyncio.wait([task])
        for w in writers:
            w.close()

    return close


def _num(v: str) -> float | str:
    """A CSV cell as a number when it is one, else the text (the Reading says what is wrong)."""
    try:
        return float(v)
    except ValueError:
        return v


def read_csv_readings(path: Path) -> Iterator[tuple[float, Item]]:
    """(time received, reading or Malformed) per row of a readings file: the service's own
    readings.csv (every row, accepted or not: replay feeds the same input again) or a plain CSV
    with columns sensor,t,x_m,y_m,value (received at t). Rows of rejected-as-malformed input
    are replayed as malformed."""
    with open(path, newline="") as fh:
        rows = csv.DictReader(fh)
        need = {"sensor", "t", "x_m", "y_m", "value"}
        if rows.fieldnames is None or not need <= set(rows.fieldnames):
            raise ConfigError("READINGS", str(path), f"needs the columns {sorted(need)}")
        for k, row in enumerate(rows, start=2):
            reason = row.get("reason") or ""
            t_rx = row.get("t_received_s") or row["t"]
            try:
                t_rx_f = float(t_rx)
            except ValueError:
                raise ConfigError(
                    "READINGS", f"{path}:{k}", f"t_received_s {t_rx!r} is not a number"
                ) from None
            if reason.startswith("malformed") or not row["sensor"]:
                yield t_rx_f, Malformed(row.get("value", ""), reason or "malformed")
                continue
            raw = row["sensor"]
            sensor: int | str = int(raw) if raw.isdigit() else raw
            cols = ("t", "x_m", "y_m", "value")
            vals = [_num(row[c]) for c in cols]
            wind = wind_from_cell(row["value"])  # a weather station's row (readings.wind_cell)
            try:  # each cell checked as Reading checks it, so the same field is named
                if wind is not None:
                    names = ("t", "x_m", "y_m", "wind_m_s", "wind_from_deg")
                    cells = zip(names, (*vals[:3], *map(_num, wind)), strict=True)
                    reading: Reading | WindReading = WindReading(
                        sensor, *(real(c, val, error=ReadingError) for c, val in cells)
                    )
                else:
                    t, x, y, v = (real(c, val, error=ReadingError) for c, val in zip(cols, vals, strict=True))
                    reading = Reading(sensor, t, x, y, v)
            except ReadingError as exc:
                yield t_rx_f, Malformed(",".join(map(str, vals)), f"malformed: {exc}")
            else:
                yield t_rx_f, reading
            if not math.isfinite(t_rx_f):
                raise ConfigError("READINGS", f"{path}:{k}", "t_received_s must be finite")
