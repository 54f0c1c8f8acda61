"""Telemetry logs (.tlog): each record an 8-byte big-endian microsecond timestamp + one raw frame.

The format QGroundControl, MAVProxy and pymavlink read (``mavutil.mavlink_connection(path)``
gives every message back with ``msg._timestamp`` in seconds). Both directions go in one file.
Every record is flushed before the asyncio loop that wrote it runs its next callbacks (one flush
per loop iteration, not per frame: a burst of telemetry is one system call), or at once outside
a loop, so a killed process leaves a log readable up to its last iteration's frames.
"""

from __future__ import annotations

import asyncio
import struct
import time
from collections.abc import Callable
from pathlib import Path

_STAMP = struct.Struct(">Q")


class TlogWriter:
    """Appends raw MAVLink frames to a .tlog file, stamped by ``clock`` (seconds; default wall
    time since the epoch, as pymavlink's own logs)."""

    def __init__(self, path: str | Path, clock: Callable[[], float] = time.time) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._f = open(self.path, "ab")  # noqa: SIM115 (kept open for the life of the link)
        self._clock = clock
        self.records = 0
        self._flush_due = False
        self.error = ""  # why the file can no longer be written (a full disk): it is closed

    def _failed(self, exc: OSError) -> None:
        """The file cannot be written: note why and stop writing it (the link must fly on)."""
        self.error = f"{self.path}: {exc.strerror or exc}"
        try:
            self._f.close()
        except OSError:
            pass

    def write(self, frame: bytes, t_s: float | None = None) -> None:
        """Record one frame (bytes of exactly one MAVLink packet), flushed once the running
        loop's current callbacks are done (at once when no loop runs in this thread)."""
        if self._f.closed or not frame:
            return
        t = self._clock() if t_s is None else t_s
        try:
            self._f.write(_STAMP.pack(max(0, int(round(t * 1e6)))) + bytes(frame))
        except OSError as exc:
            self._failed(exc)
            return
        self.records += 1
        if self._flush_due:
            return
        try:
            loop = asyncio.get_running_loop()
        except RuntimeError:
            self.flush()
            return
        self._flush_due = True
        loop.call_soon(self.flush)

    def flush(self) -> None:
        """Flush the file (the loop's call after a burst of writes)."""
        self._flush_due = False
        if not self._f.closed:
            try:
                self._f.flush()
            except OSError as exc:
                self._failed(exc)

    def close(self) -> None:
        """Close the file."""
        if not self._f.closed:
            try:
                self._f.close()
            except OSError as exc:
                self._failed(exc)

    def __enter__(self) -> TlogWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class VehicleTlog:
    """A tlog whose path may name the vehicle: ``run/vehicle-{sysid}.tlog`` opens once
    ``known(sysid)`` is called; the frames written before wait in memory (up to ``max_early``)
    and go first, with their own stamps. A path without ``{sysid}`` opens at once."""

    def __init__(
        self,
        path: str | Path,
        sysid: int | None = None,
        max_early: int = 100_000,
        clock: Callable[[], float] = time.time,
    ) -> None:
        self.template = str(path)
        self._clock = clock
        self._max_early = max_early
        self._early: list[tuple[float, bytes]] = []
        self.writer: TlogWriter | None = None
        if "{sysid}" not in self.template:
            self.writer = TlogWriter(self.template, clock)
        elif sysid is not None:
            self.known(sysid)

    def known(self, sysid: int) -> None:
        """The vehicle's system id: the file opens, the frames held so far go first."""
        if self.writer is not None:
            return
        self.writer = TlogWriter(self.template.replace("{sysid}", str(sysid)), self._clock)
        for t, frame in self._early:
            self.writer.write(frame, t_s=t)
        self._early.clear()

    def write(self, frame: bytes) -> None:
        """Record one frame (held in memory until the vehicle's id is known)."""
        if self.writer is not None:
            self.writer.write(frame)
        elif len(self._early) < self._max_early:
            self._early.append((self._clock(), bytes(frame)))

    @property
    def error(self) -> str:
        """Why the file could no longer be written ("" while it can)."""
        return "" if self.writer is None else self.writer.error

    @property
    def path(self) -> Path | None:
        """The file written, None until it is open."""
        return None if self.writer is None else self.writer.path

    def close(self) -> None:
        """Close the file."""
        if self.writer is not None:
            self.writer.close()
