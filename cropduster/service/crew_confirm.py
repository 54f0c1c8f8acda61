"""`fly --refill-confirm`: the crew confirms each refill on the planner's terminal, a line on
stdin (docs/reference.md#refills-confirmed-by-the-crew), instead of the planner counting the tank
full after `vehicles.refill_s` on the ground.

An empty line confirms every drone waiting at its station; a line with a number confirms the
drone of that MAVLink system id. A line read while no drone waits confirms nothing (a stray
Enter never counts a refill that has not been done yet). What is said to the crew goes to the
caller's `say` (`fly`: its terminal lines), by default to this module's logger as warnings
(shown even where logging is not set up: the crew must act on them).
"""

from __future__ import annotations

import logging
import queue
import sys
import threading
from collections.abc import Callable
from typing import TextIO

__all__ = ["CrewConfirm"]

log = logging.getLogger(__name__)


class CrewConfirm:
    """The crew's confirmations: lines from a stream, read on a thread, matched on the tick to
    the drones waiting landed at their station."""

    def __init__(self, stream: TextIO, say: Callable[[str], None] | None = None) -> None:
        self._lines: queue.SimpleQueue[str | None] = queue.SimpleQueue()
        self._say = say or log.warning
        self.waiting: dict[int, float] = {}  # sysid -> mission time it began waiting
        self.closed = False
        threading.Thread(target=self._read, args=(stream,), name="refill-confirm", daemon=True).start()

    @classmethod
    def stdin(cls, say: Callable[[str], None] | None = None) -> CrewConfirm:
        """Confirmations typed on the planner's terminal, the crew's messages to `say`."""
        return cls(sys.stdin, say)

    def _read(self, stream: TextIO) -> None:
        """The reader thread: each line into the queue, None at the end of the stream."""
        try:
            for line in stream:
                self._lines.put(line.strip())
        except (OSError, ValueError):
            pass
        self._lines.put(None)

    def wait(self, sysid: int, t_s: float) -> None:
        """Drone `sysid` is landed at its station for a refill: ask the crew, once."""
        if sysid not in self.waiting:
            self.waiting[sysid] = t_s
            self._say(
                f"drone {sysid} is at the refill station (t = {t_s:.1f} s), pump off: "
                f"refill it, then press Enter (or type {sysid} and Enter)"
            )

    def leave(self, sysid: int) -> None:
        """Drone `sysid` is no longer landed at its station (taken off, moved): not waiting."""
        self.waiting.pop(sysid, None)

    def confirmed(self, t_s: float) -> set[int]:
        """The drones confirmed by the lines read since the last call, no longer waiting."""
        done: set[int] = set()
        while True:
            try:
                line = self._lines.get_nowait()
            except queue.Empty:
                break
            if line is None:
                if not self.closed:
                    self._say("standard input closed: no further refill can be confirmed")
                self.closed = True
                continue
            done |= self._match(line, t_s)
        for s in done:
            self.waiting.pop(s, None)
        return done

    def _match(self, line: str, t_s: float) -> set[int]:
        """The waiting drones one line confirms (said back to the crew)."""
        if line == "":
            got = set(self.waiting)
        elif line.isdigit() and int(line) in self.waiting:
            got = {int(line)}
        else:
            waiting = ", ".join(str(s) for s in sorted(self.waiting)) or "none"
            self._say(f"refill confirmation {line!r} ignored: drones waiting at a station: {waiting}")
            return set()
        for s in sorted(got):
            self._say(f"drone {s}: refill confirmed by the crew at t = {t_s:.1f} s")
        return got
