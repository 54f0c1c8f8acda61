"""What the planner knows of a vehicle's pump guard, from what the guard sends: its STATUSTEXT
announcement (version, configuration hash), and once a second NAMED_VALUE_FLOAT CDG_OK (a bit per
active condition) and CDG_HHI/CDG_HLO (the hash's halves). A link feeds `GuardMonitor` with those
messages; `prepare` and `fly` ask it whether the guard runs with the right configuration."""

from __future__ import annotations

import asyncio
import time
from collections.abc import Callable

from cropduster.onboard.config import CONDITION_BITS, hash_from_halves, parse_announcement

ALIVE_S = 3.0  # a guard silent this long (three reports missed) is not running


class GuardMonitor:
    """The guard's last announced version and hash, last report time and conditions."""

    def __init__(self, clock: Callable[[], float] = time.monotonic) -> None:
        self.clock = clock
        self.reset()

    def reset(self) -> None:
        """Forget everything (before a reboot)."""
        self.version: int | None = None
        self.hash: int | None = None
        self.bits: int | None = None
        self.last_report_s: float | None = None
        self._hhi: float | None = None

    def on_statustext(self, text: str) -> None:
        """A STATUSTEXT from the vehicle: the guard's announcement sets version and hash."""
        got = parse_announcement(text)
        if got is not None:
            self.version, self.hash = got

    def on_named_float(self, name: str, value: float) -> None:
        """A NAMED_VALUE_FLOAT from the vehicle: CDG_OK, CDG_HHI, CDG_HLO (sent in that order)."""
        if name == "CDG_OK":
            self.bits = int(value)
            self.last_report_s = self.clock()
        elif name == "CDG_HHI":
            self._hhi = value
        elif name == "CDG_HLO" and self._hhi is not None:
            self.hash = hash_from_halves(self._hhi, value)

    def alive(self) -> bool:
        """Has the guard reported within ALIVE_S?"""
        return self.last_report_s is not None and self.clock() - self.last_report_s <= ALIVE_S

    def running(self, want_hash: int) -> bool:
        """Alive, with configuration ``want_hash``."""
        return self.alive() and self.hash == want_hash

    def conditions(self) -> list[str]:
        """The names of the conditions the guard last reported as forcing the pump off."""
        bits = self.bits or 0
        return [name for name, bit in CONDITION_BITS.items() if bits & bit]

    async def wait_running(self, want_hash: int, timeout_s: float, poll_s: float = 0.05) -> bool:
        """Wait (wall time) until `running`; False after ``timeout_s``."""
        loop = asyncio.get_running_loop()
        end = loop.time() + timeout_s
        while not self.running(want_hash):
            if loop.time() >= end:
                return False
            await asyncio.sleep(poll_s)
        return True
