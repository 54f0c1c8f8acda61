"""Sensor ingest for the service: a UDP listener, a TCP line stream, or a CSV file (replay).

Every datagram or line becomes a `Reading` (cropduster.sensors.decode) or a `Malformed` naming
what is wrong; both go into one bounded queue. A full queue refuses the newest item and counts
it (`overflow`), and hands it to `on_overflow` so the run log still records it: nothing is
dropped silently. Each item keeps its own arrival time (the queue's clock, read when its datagram
or line arrived), so a backlog drained late is not late input. Validation against the mission
(ReadingValidator) is the service's, at its tick.
A TCP gateway that drops the connection is reconnected, and each drop is logged as a warning.
"""

from __future__ import annotations

import asyncio
import csv
import logging
import math
from collections import deque
from collections.abc import Awaitable, Callable, Iterator
from dataclasses import dataclass
from pathlib import Path

from cropduster.errors import ConfigError
from cropduster.sensors import Reading, ReadingError, decode

__all__ = ["Malformed", "ReadingQueue", "SensorSpec", "parse_sensors", "open_sensors", "read_csv_readings"]

log = logging.getLogger(__name__)
Closer = Callable[[], Awaitable[None]]


@dataclass(frozen=True)
class Malformed:
    """Input that is not a reading: the raw text (shortened) and the decoder's reason."""

    raw: str
    reason: str


Item = Reading | Malformed


class ReadingQueue:
    """A bounded FIFO of readings; overflow is refused, counted and reported, never silent."""

    def __init__(
        self,
        maxsize: int = 100_000,
        on_overflow: Callable[[Item], None] | None = None,
        clock: Callable[[], float] | None = None,
    ) -> None:
        self.maxsize = int(maxsize)
        self.overflow = 0
        self.received = 0
        self.on_overflow = on_overflow
        self.clock = clock  # mission clock: each item's arrival (a late drain is not a late arrival)
        self._q: deque[tuple[float | None, Item]] = deque()

    def put(self, item: Item) -> None:
        """Queue ``item`` stamped with its arrival, or refuse it (counted) when full."""
        self.received += 1
        if len(self._q) >= self.maxsize:
            self.overflow += 1
            if self.on_overflow is not None:
                self.on_overflow(item)
            return
        self._q.append((self.clock() if self.clock is not None else None, item))

    def put_data(self, data: bytes | str) -> None:
        """Queue one datagram or line: its Reading, or a Malformed naming why it is not one."""
        try:
            self.put(decode(data))
        except ReadingError as exc:
            text = data.decode("utf-8", "replace") if isinstance(data, bytes) else data
            self.put(Malformed(text[:200], str(exc)))

    def drain(self) -> list[Item]:
        """Every queued item, oldest first; the queue is empty after."""
        return [item for _, item in self.drain_timed()]

    def drain_timed(self) -> list[tuple[float | None, Item]]:
        """Every queued (arrival time on the queue's clock or None without one, item), oldest
        first; the queue is empty after."""
        out = list(self._q)
        self._q.clear()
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


class _Udp(asyncio.DatagramProtocol):
    """Each datagram into the queue."""

    def __init__(self, queue: ReadingQueue) -> None:
        self.queue = queue

    def datagram_received(self, data: bytes, addr) -> None:
        """One datagram into the queue."""
        self.queue.put_data(data)


async def open_sensors(spec: SensorSpec, queue: ReadingQueue) -> Closer:
    """Start feeding `queue` from a UDP or TCP source; returns its async closer. ConfigError if
    the socket cannot be opened (port taken, nobody listening)."""
    loop = asyncio.get_running_loop()
    if spec.kind == "udp":
        try:
            tr, _ = await loop.create_datagram_endpoint(
                lambda: _Udp(queue), local_addr=(spec.host, spec.port)
            )
        except OSError as exc:
            raise ConfigError("--sensors", f"udp:{spec.host}:{spec.port}", exc.strerror or str(exc)) from None
        sock = tr.get_extra_info("socket")
        import socket

        sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 22)  # bursts of ~300 datagrams

        async def close_udp() -> None:
            """Close the socket."""
            tr.close()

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
                            queue.put_data(line.strip())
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
            sensor: int | str = row["sensor"]
            if sensor.isdigit():
                sensor = int(sensor)
            vals = [_num(row[c]) for c in ("t", "x_m", "y_m", "value")]
            try:
                yield t_rx_f, Reading(sensor, *vals)
            except ReadingError as exc:
                yield t_rx_f, Malformed(",".join(map(str, vals)), f"malformed: {exc}")
            if not math.isfinite(t_rx_f):
                raise ConfigError("READINGS", f"{path}:{k}", "t_received_s must be finite")
