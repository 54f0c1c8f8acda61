"""The simulated clock: runs ``speedup`` times faster than the wall clock it is anchored to."""

from __future__ import annotations

import asyncio
import math
import time
from collections.abc import Callable


class SimClock:
    """Simulated seconds since start = speedup x wall seconds since start (monotonic)."""

    def __init__(self, speedup: float = 1.0, wall: Callable[[], float] = time.monotonic) -> None:
        if not (isinstance(speedup, int | float) and math.isfinite(speedup) and speedup > 0):
            raise ValueError(f"speedup = {speedup!r}: must be a finite number > 0")
        self.speedup = float(speedup)
        self._wall = wall
        self._t0 = wall()

    def now(self) -> float:
        """Simulated seconds since the clock started."""
        return (self._wall() - self._t0) * self.speedup

    def at(self, wall_s: float) -> float:
        """The simulated time of a stamp ``wall_s`` of the wall clock this one is anchored to
        (``time.monotonic()`` by default: one clock for every process of the machine)."""
        return (wall_s - self._t0) * self.speedup

    def wall_seconds(self, sim_seconds: float) -> float:
        """How long ``sim_seconds`` of simulated time lasts on the wall clock."""
        return sim_seconds / self.speedup

    async def sleep(self, sim_seconds: float) -> None:
        await asyncio.sleep(max(0.0, sim_seconds) / self.speedup)


class ManualClock:
    """A clock that moves only when told (deterministic unit tests of the vehicle logic)."""

    speedup = 1.0

    def __init__(self, t: float = 0.0) -> None:
        self.t = t

    def now(self) -> float:
        return self.t

    def advance(self, dt: float) -> float:
        self.t += dt
        return self.t

    def wall_seconds(self, sim_seconds: float) -> float:
        return sim_seconds
