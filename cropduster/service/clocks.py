"""The clocks of a flight: the mission clock (`MissionClock`) and each vehicle's own.

A vehicle's own clock against ours (`ClockCheck`): the rate at which its telemetry's
``time_boot_ms`` advances per wall second is the speed it runs at (1 for hardware, SITL's or the
emulator's --speedup), so a ``cropduster fly --speedup`` the vehicles do not run at is caught
from their frames.

Frames are read as raw bytes (the links' ``frame_listeners``): MAVLink 1 or 2, the messages whose
payload starts with a uint32 ``time_boot_ms`` (GLOBAL_POSITION_INT, LOCAL_POSITION_NED, ATTITUDE).
The rate is measured between the least-delayed frames at both ends of everything heard since the
vehicle booted (a clock that goes back is a reboot: start again), so frames delayed by a busy
loop do not move it.
"""

from __future__ import annotations

import asyncio
import math
import time
from collections.abc import Callable

from cropduster.link.codec import frame_payload

__all__ = ["TIMED_MESSAGES", "boot_ms", "ClockCheck", "MissionClock"]

TIMED_MESSAGES = frozenset({30, 32, 33})  # ATTITUDE, LOCAL_POSITION_NED, GLOBAL_POSITION_INT
# A measured rate off the expected one by more than this factor (either way) stops the flight: a
# simulator in a thread of a loaded machine stalls for a tenth of a second now and then, and
# every vehicle-second figure (link timeout, refill) tolerates half again.
TOLERANCE = 1.5
MIN_WALL_S = 1.0  # the verdict needs this much wall time of telemetry ...
MIN_VEHICLE_S = 3.0  # ... and this much of the expected vehicle time (3 s at speedup 1)
MIN_SAMPLES = 8
MAX_SAMPLES = 512


class MissionClock:
    """Mission seconds = monotonic wall seconds since start x speedup (the vehicles' simulation
    speedup; 1 for hardware)."""

    def __init__(self, speedup: float) -> None:
        self.speedup = float(speedup)
        self.t0 = time.monotonic()

    def now(self) -> float:
        """Mission seconds now."""
        return (time.monotonic() - self.t0) * self.speedup

    def at(self, monotonic_s: float | None) -> float:
        """The mission time of a ``time.monotonic()`` stamp (-inf for None: never)."""
        return -math.inf if monotonic_s is None else (monotonic_s - self.t0) * self.speedup

    async def sleep_until(self, t_s: float) -> None:
        """Sleep until mission time ``t_s`` (at once if it has passed)."""
        delay = self.t0 + t_s / self.speedup - time.monotonic()
        if delay > 0:
            await asyncio.sleep(delay)


def boot_ms(frame: bytes) -> int | None:
    """The ``time_boot_ms`` of a MAVLink frame of one of TIMED_MESSAGES, else None."""
    got = frame_payload(frame)
    if got is None or got[0] not in TIMED_MESSAGES:
        return None
    return int.from_bytes(got[1][:4].ljust(4, b"\0"), "little")


class ClockCheck:
    """One vehicle's clock rate against ``speedup`` (vehicle seconds per wall second expected)."""

    def __init__(self, speedup: float, wall: Callable[[], float] = time.monotonic) -> None:
        self.speedup = float(speedup)
        self._wall = wall
        self._samples: list[tuple[float, float]] = []  # (wall, boot) s, thinned to MAX_SAMPLES

    def frame(self, data: bytes) -> None:
        """A frame from the vehicle (a link's frame listener)."""
        ms = boot_ms(data)
        if ms is not None:
            self.sample(self._wall(), ms / 1000.0)

    def sample(self, wall_s: float, boot_s: float) -> None:
        """One (wall, vehicle boot) time pair, in seconds."""
        s = self._samples
        if s and boot_s < s[-1][1] - 1.0:  # its clock went back: a reboot
            s.clear()
        s.append((wall_s, boot_s))
        if len(s) > MAX_SAMPLES:
            del s[1:-1:2]  # every other one, the first and the last kept

    def rate(self) -> float | None:
        """Vehicle seconds per wall second, once enough telemetry was heard (else None): between
        the least-delayed frame of the first quarter of the window and that of the last quarter
        (a frame arrives late, never early, so a busy loop or emulator cannot make it look fast
        and a few timely frames are enough)."""
        s = self._samples
        if len(s) < MIN_SAMPLES:
            return None
        w0, w1 = s[0][0], s[-1][0]
        if w1 - w0 < max(MIN_WALL_S, MIN_VEHICLE_S / self.speedup):
            return None
        q = (w1 - w0) / 4

        def timely(part: list[tuple[float, float]]) -> tuple[float, float]:
            """The least-delayed (wall, boot) pair of `part`."""
            return min(part, key=lambda p: p[0] - p[1] / self.speedup)

        a = timely([p for p in s if p[0] <= w0 + q])
        b = timely([p for p in s if p[0] >= w1 - q])
        if b[0] - a[0] <= 0:
            return None
        return (b[1] - a[1]) / (b[0] - a[0])

    def mismatch(self) -> float | None:
        """The measured rate when it is off ``speedup`` by more than TOLERANCE, else None."""
        r = self.rate()
        if r is None:
            return None
        if r <= 0 or not (1 / TOLERANCE <= r / self.speedup <= TOLERANCE):
            return r
        return None
