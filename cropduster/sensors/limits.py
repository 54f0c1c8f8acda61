"""Bounds on what a flood of sensor datagrams can cost (docs/reference.md, Robustness):

- ``SourceLimiter``: a token bucket per source address (and one over all sources), refilled on the
  mission clock, so a sender beyond its share is refused before its datagram is even parsed;
  the number of sources tracked is bounded (the rest share one bucket);
- ``RefusalLog``: refused readings counted exactly per reason and told at most once per reason
  per second of wall time, with the counts since the last line.
"""

from __future__ import annotations

import logging
import time
from collections import Counter
from collections.abc import Callable

__all__ = ["MAX_SOURCES", "SAMPLE_BURST", "SAMPLE_PER_S", "RefusalLog", "RowSampler", "SourceLimiter"]

log = logging.getLogger("cropduster.sensors")
MAX_SOURCES = 256  # sources with a bucket of their own; any further ones share one
# what an honest network also produces now and then (noise, a late or repeated datagram): told
# at INFO (shown with -v); every other reason, a sign of an attack or a fault, at WARNING
ROUTINE = frozenset({"negative", "stale", "duplicate", "out-of-order", "overflow"})
OTHERS = ("*", 0)
SAMPLE_PER_S = 20.0  # rejected rows kept for readings.csv per reason per mission second, sustained
SAMPLE_BURST = 10_000.0  # ... and at once (a gateway's backlog, refused as stale, is kept whole)


class _Bucket:
    """Tokens refilled at `rate` per second of the clock, up to `burst`."""

    __slots__ = ("tokens", "t")

    def __init__(self, burst: float, t: float) -> None:
        self.tokens = burst
        self.t = t


class SourceLimiter:
    """Per-source and total token buckets: `admit(source)` is False for a datagram over either.

    ``rate_s`` datagrams per clock second per source (burst ``burst``); all sources together
    ``total_factor`` times that. The clock is the mission clock, so a faster ``--speedup``
    (readings sent faster) gets a proportionally larger share in wall time."""

    def __init__(
        self, rate_s: float, burst: float, clock: Callable[[], float], total_factor: float = 2.0
    ) -> None:
        self.rate_s = float(rate_s)
        self.burst = float(burst)
        self.clock = clock
        self.total_factor = float(total_factor)
        self._buckets: dict[object, _Bucket] = {}
        self._total: _Bucket | None = None
        self.refused = 0

    def _take(self, b: _Bucket, rate: float, burst: float, now: float) -> bool:
        """One token from `b`, refilled to `now` first."""
        if now > b.t:
            b.tokens = min(burst, b.tokens + (now - b.t) * rate)
            b.t = now
        if b.tokens >= 1.0:
            b.tokens -= 1.0
            return True
        return False

    def admit(self, source: object, now: float | None = None) -> bool:
        """Whether one datagram from `source` is within both its own and the total share
        (``now``: the clock, when the caller read it already)."""
        now = self.clock() if now is None else now
        b = self._buckets.get(source)
        if b is None:
            if len(self._buckets) >= MAX_SOURCES:
                source = OTHERS
                b = self._buckets.get(source)
            if b is None:
                b = self._buckets[source] = _Bucket(self.burst, now)
        total = self._total
        if total is None:
            total = self._total = _Bucket(self.burst * self.total_factor, now)
        if self._take(b, self.rate_s, self.burst, now) and self._take(
            total, self.rate_s * self.total_factor, self.burst * self.total_factor, now
        ):
            return True
        self.refused += 1
        return False


class RefusalLog:
    """Counts refused readings by reason (exact) and logs them at a bounded rate: at most one
    line per reason per `period_s` wall seconds, carrying the count since its last line."""

    def __init__(self, period_s: float = 1.0, wall: Callable[[], float] = time.monotonic) -> None:
        self.period_s = float(period_s)
        self.wall = wall
        self.counts: Counter[str] = Counter()
        self._unsaid: Counter[str] = Counter()
        self._said: dict[str, float] = {}
        self.lines = 0

    def add(self, reason: str, n: int = 1, example: object = None) -> None:
        """Count `n` refusals for `reason`; log a line when this reason's last was long enough ago."""
        if n <= 0:
            return
        self.counts[reason] += n
        self._unsaid[reason] += n
        now = self.wall()
        last = self._said.get(reason)
        if last is None or now - last >= self.period_s:
            self._say(reason, now, example)

    def _say(self, reason: str, now: float, example: object) -> None:
        """One line for `reason` with its count since the last."""
        n = self._unsaid.pop(reason, 0)
        since = "" if reason not in self._said else f" in the last {now - self._said[reason]:.1f} s"
        ex = "" if example is None else f" (e.g. {str(example)[:80]})"
        level = logging.INFO if reason in ROUTINE else logging.WARNING
        log.log(level, "sensors: %d readings refused as %s%s%s", n, reason, since, ex)
        self._said[reason] = now
        self.lines += 1

    def flush(self) -> None:
        """Log what was counted and not yet told (at the end of a run)."""
        now = self.wall()
        for reason in sorted(self._unsaid):
            self._say(reason, now, None)


class RowSampler:
    """Which rejected readings get a readings.csv row: a token bucket per reason on the mission
    clock (SAMPLE_BURST rows at once, SAMPLE_PER_S a second after), so the disk a flood costs
    is bounded whatever its rate; the counts stay exact elsewhere."""

    def __init__(self, rate_s: float = SAMPLE_PER_S, burst: float = SAMPLE_BURST) -> None:
        self.rate_s = float(rate_s)
        self.burst = float(burst)
        self._buckets: dict[str, _Bucket] = {}

    def keep(self, reason: str, t_s: float | None) -> bool:
        """Whether this rejected reading of `reason`, received at mission time t_s, is logged."""
        now = 0.0 if t_s is None else float(t_s)
        b = self._buckets.get(reason)
        if b is None:
            b = self._buckets[reason] = _Bucket(self.burst, now)
        if now > b.t:
            b.tokens = min(self.burst, b.tokens + (now - b.t) * self.rate_s)
            b.t = now
        if b.tokens >= 1.0:
            b.tokens -= 1.0
            return True
        return False
