"""The demo's progress line while it flies: the planner's mission time (its last tick, and how far
that is behind the mission clock when it lags), drones airborne, the estimated pest.

On a terminal one line is rewritten in place every TTY_EVERY_S wall seconds; into a file or a
pipe a plain line is written every PLAIN_EVERY_S, so a log stays readable.
"""

from __future__ import annotations

import asyncio
import sys
from collections.abc import Callable
from typing import TYPE_CHECKING, TextIO

from cropduster.cli.logs import before_each_line

if TYPE_CHECKING:
    from cropduster.cli.running import Starter
    from cropduster.service.lifecycle import Service

__all__ = [
    "AIRBORNE_M",
    "BEHIND_S",
    "PLAIN_EVERY_S",
    "TTY_EVERY_S",
    "ProgressLine",
    "progress_starter",
    "progress_text",
]

TTY_EVERY_S = 5.0  # wall seconds between updates of the line on a terminal
PLAIN_EVERY_S = 10.0  # wall seconds between plain lines into a file or a pipe
AIRBORNE_M = 0.5  # a drone armed and higher than this above home counts as airborne
BEHIND_S = 1.0  # mission seconds of lag from which the line says the planner is behind


class ProgressLine:
    """One status line: rewritten in place on a terminal (carriage return, erase to the end of
    the line), a new line each time otherwise. A log line printed meanwhile ends it first."""

    def __init__(self, stream: TextIO | None = None) -> None:
        self.stream = stream if stream is not None else sys.stdout
        self.tty = bool(getattr(self.stream, "isatty", lambda: False)())
        self.every_s = TTY_EVERY_S if self.tty else PLAIN_EVERY_S
        self._open = False  # a terminal line is showing and not yet ended
        self._unhook: Callable[[], None] | None = None

    def show(self, text: str) -> None:
        """Put `text` on the line (a terminal) or below the last (anything else)."""
        if self.tty:
            self.stream.write(f"\r{text}\x1b[K")
            self._open = True
            if self._unhook is None:
                self._unhook = before_each_line(self.end)
        else:
            self.stream.write(text + "\n")
        self.stream.flush()

    def end(self) -> None:
        """End a terminal line that is showing, so what is printed next starts on its own."""
        if self._open:
            self.stream.write("\n")
            self.stream.flush()
            self._open = False

    def close(self) -> None:
        """End the line and stop listening for log lines."""
        self.end()
        if self._unhook is not None:
            self._unhook()
            self._unhook = None


def progress_text(svc: Service, prefix: str = "cropduster demo") -> str:
    """`PREFIX: t = 123 / 600 s, 3/4 drones airborne, estimated pest 8.41` from the service: t is
    its last tick's, followed by `(N s behind the clock)` when the clock is BEHIND_S ahead."""
    airborne = sum(1 for d in svc.drones if d.link.state.armed and (d.link.state.alt_m or 0.0) > AIRBORNE_M)
    amounts = svc.series["amount_estimate"]
    pest = f"estimated pest {amounts[-1]:.3g}" if amounts else "no estimate yet"
    behind = svc.clock.now() - svc.t
    lag = f" ({behind:.0f} s behind the clock)" if behind >= BEHIND_S else ""
    return (
        f"{prefix}: t = {svc.t:.0f} / {svc.duration_s:g} s{lag}, "
        f"{airborne}/{len(svc.drones)} drones airborne, {pest}"
    )


def progress_starter(line: ProgressLine) -> Starter:
    """A task (for cropduster.cli.running.fly_with) that shows progress_text on `line` at once
    and then every `line.every_s` wall seconds, and closes the line when it is cancelled."""

    async def show(svc: Service) -> None:
        try:
            while True:
                line.show(progress_text(svc))
                await asyncio.sleep(line.every_s)
        finally:
            line.close()

    return show
