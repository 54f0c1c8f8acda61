"""The sensor clock offset an attacker cannot move (docs/design.md, Sensor clock offset).

Each registered sensor has its own offset: the largest bound ``t - t_received`` among its readings
in the latest batch it was heard in (and heard within the last two windows of
``sensors.max_age_s``) that passed every other check, each bound clipped to the ``ceiling`` (the
offset and the tolerance: a reading refused as ``future`` counts as no further ahead than that).
The network's offset follows the median of those over the registered sensors, both ways, at most
``sensors.max_clock_step_s`` per minute of mission time (a token bucket holding one step); down
only as far as the highest median of the last window (and of the last batch before it, however
long ago), since a delay on the way only lowers bounds: a gateway's backlog (older samples
arriving late) lowers the median for the batches it takes to drain, a clock that went back
lowers it for good. Back up to the highest offset it has held it returns freely: a delay
cannot raise a bound, so the network's median coming back to that level is the delay ending (a
stalled gateway, a starved planner reading late), and honest fresh readings are not held
``future`` for minutes while a step a minute climbs back; only beyond that level is a rise a
clock moving ahead, a step a minute. In the settling window (one window after the first
measurement) it may only rise, freely: a first batch that waited, or a backlog sent oldest
first, cannot hold it low. A
minority of sensors cannot move the median in any batch (a liar's offset is its own, not a
window's maximum), a whole network moves it a step a minute once settled. Once settled, a
sensor whose own offset is ahead of the network's (the offset, or the median when that is higher) by more than
``sensors.clock_tolerance_s`` and the ``spread_s`` (one ``sensors.period_s``: a batch a tick cut
mid-period holds some sensors' next sample and not the others') is refused as ``clock``
(behind, it may be a delay on the way: its readings are then ``stale`` once too old). So honest
sensors behind a backlog are neither compared with a median their backlog lowered nor told apart
by where a tick cut their stream. No clock is judged while the offset settles: a gateway's
socket buffer may hold its oldest samples and fresh ones, drained over several batches, and a
sensor's fresh sample beside its own backlog is then ``future``, its old ones accepted like
everyone's.
"""

from __future__ import annotations

import math
from collections import deque

import numpy as np

__all__ = ["ClockOffset"]


class ClockOffset:
    """Per registered slot: its own offset (its latest batch's); the network's offset."""

    def __init__(
        self, n_slots: int, tolerance_s: float, max_step_s: float, window_s: float, spread_s: float = 0.0
    ) -> None:
        self.tolerance_s = float(tolerance_s)
        self.spread_s = float(spread_s)  # how far apart a batch's cut leaves honest sensors
        self.max_step_s = float(max_step_s)
        self.window_s = max(float(window_s), 1e-9)
        self.offset_s: float | None = None  # the network's: sensor clock - mission clock
        self.median_s: float | None = None  # the median of the sensors' own, last measured
        self._own = np.full(n_slots, -math.inf)  # per slot: its latest batch's largest bound
        self._heard = np.full(n_slots, -math.inf)  # per slot: mission time it was last heard
        self._settle_until = math.inf  # mission time the settling window ends
        self._budget = self.max_step_s  # seconds the offset may still move now
        self._t: float | None = None  # mission time of the last update
        self._medians: deque[tuple[float, float]] = deque()  # (mission time, median) per batch
        self._high = -math.inf  # the highest offset held once settled

    def grow(self, n: int) -> None:
        """Room for `n` more slots (sensors registered later)."""
        self._own = np.concatenate([self._own, np.full(n, -math.inf)])
        self._heard = np.concatenate([self._heard, np.full(n, -math.inf)])

    def ceiling(self, t_s: float) -> float:
        """The largest a bound counts as now: the highest offset held and the tolerance once
        settled, no limit while settling (or before any measurement)."""
        if self.offset_s is None or t_s <= self._settle_until:
            return math.inf
        return max(self.offset_s, self.high_s) + self.tolerance_s

    @property
    def high_s(self) -> float:
        """The highest network offset held since it settled (-inf before): the level it
        returns to freely when a delay ends."""
        return self._high

    def settling(self, t_s: float) -> bool:
        """Whether the offset is still in its settling window (or not measured yet)."""
        return self.offset_s is None or t_s <= self._settle_until

    def own(self, t_s: float | None = None) -> np.ndarray:
        """Each slot's own offset (-inf: not heard within the last two windows of t_s)."""
        if t_s is None:
            t_s = self._t if self._t is not None else 0.0
        out: np.ndarray = np.where(self._heard >= t_s - 2.0 * self.window_s, self._own, -math.inf)
        return out

    def update(self, slots: np.ndarray, bounds: np.ndarray, t_s: float) -> None:
        """Take the bounds (t - t_s) of one batch's readings that passed every other check, then
        move the network's offset toward the sensors' median within the step allowed."""
        if len(slots):
            latest = np.full(len(self._own), -math.inf)
            np.maximum.at(latest, slots, bounds)
            hit = latest > -math.inf
            self._own[hit] = latest[hit]
            self._heard[hit] = t_s
        own = self.own(t_s)
        heard = own[own > -math.inf]
        if not len(heard):
            return
        m = float(np.median(heard))
        self.median_s = m
        if len(slots):
            self._remember(m, t_s)
        if self.offset_s is None:
            self.offset_s, self._t = m, t_s
            self._settle_until = t_s + self.window_s
            return
        dt = max(t_s - (self._t if self._t is not None else t_s), 0.0)
        self._t = max(t_s, self._t if self._t is not None else t_s)
        if t_s <= self._settle_until:  # a first batch that waited, a backlog: it only rises
            self.offset_s = max(self.offset_s, m)
            return
        self._budget = min(self.max_step_s, self._budget + dt * self.max_step_s / 60.0)
        if m > self.offset_s:  # back to the highest level held: a delay ended (module doc)
            self.offset_s = max(self.offset_s, min(m, self._high))
        target = m if m >= self.offset_s else min(self.offset_s, self.recent_high())
        move = min(max(target - self.offset_s, -self._budget), self._budget)
        self._budget -= abs(move)
        self.offset_s += move
        self._high = max(self._high, self.offset_s)

    def _remember(self, m: float, t_s: float) -> None:
        """Keep a batch's median: those of the last window, and the one batch before it."""
        ms = self._medians
        ms.append((t_s, m))
        while len(ms) >= 2 and ms[1][0] <= t_s - self.window_s:
            ms.popleft()

    def recent_high(self) -> float:
        """The highest median of the last window's batches and the batch before them (-inf:
        none yet): how low the offset may go now."""
        return max((m for _, m in self._medians), default=-math.inf)

    def disagrees(self, slots: np.ndarray) -> np.ndarray:
        """True where a registered slot's own offset is ahead of the network's (the offset, or
        the median when higher) by more than the tolerance and the spread (no reading arrives
        before it was taken, so that is its clock; behind may be a delay on the way; a batch
        cut mid-period leaves honest sensors' latest samples a period apart); -1 slots never, nor
        any slot while the offset settles (a backlog drains over several batches, and a sensor's
        fresh sample beside its own backlog looks like a clock ahead: which side is delayed, none
        can tell yet, so its early samples are ``future`` and the rest taken as a delay)."""
        out = np.zeros(len(slots), dtype=bool)
        offset = self.offset_s
        if self.median_s is None or offset is None or self._t is None or self.settling(self._t):
            return out  # nothing to judge by yet
        known = slots >= 0
        own = self.own()[slots[known]]
        ahead = own - max(self.median_s, offset)  # behind is a delay, not a clock
        out[known] = ahead > self.tolerance_s + self.spread_s
        return out
