"""Telemetry logs (.tlog): each record an 8-byte big-endian microsecond timestamp + one raw frame.

The format QGroundControl, MAVProxy and pymavlink read (``mavutil.mavlink_connection(path)``
gives every message back with ``msg._timestamp`` in seconds). Both directions go in one file;
every record is flushed, so a killed process leaves a log readable up to its last frame.
"""

from __future__ import annotations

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

    def write(self, frame: bytes, t_s: float | None = None) -> None:
        """Record one frame (bytes of exactly one MAVLink packet), flushed at once."""
        if self._f.closed or not frame:
            return
        t = self._clock() if t_s is None else t_s
        self._f.write(_STAMP.pack(max(0, int(round(t * 1e6)))) + bytes(frame))
        self._f.flush()
        self.records += 1

    def close(self) -> None:
        if not self._f.closed:
            self._f.close()

    def __enter__(self) -> TlogWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
