"""The sensor clock offset an attacker cannot move (docs/design.md, Sensor clock offset).

Each registered sensor has its own offset: the largest bound ``t - t_received`` of its readings
that passed every other check and are not ``future``, over the last one to two windows
(``sensors.max_age_s`` each), so a delayed reading only lowers a bound and an old bound ages
out. The network's offset follows the median of those over the registered sensors heard, both
ways, but moves at most
``sensors.max_clock_step_s`` per minute of mission time (a token bucket holding one step). In the
settling window (one window after the first measurement) it may only rise, toward the
least-delayed figure, by one window at most (so a first batch that waited cannot hold it low, and
an attacker there moves it by at most ``sensors.max_age_s``): bounds above that never count. A
sensor whose own offset is farther than ``sensors.clock_tolerance_s`` from the median is refused
as ``clock``.
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["ClockOffset"]


class ClockOffset:
    """Per registered slot: its own offset (rolling max of bounds); the network's offset."""

    def __init__(self, n_slots: int, tolerance_s: float, max_step_s: float, window_s: float) -> None:
        self.tolerance_s = float(tolerance_s)
        self.max_step_s = float(max_step_s)
        self.window_s = max(float(window_s), 1e-9)
        self.offset_s: float | None = None  # the network's: sensor clock - mission clock
        self.median_s: float | None = None  # the median of the sensors' own, last measured
        self.first_s = 0.0  # the first measurement (the settling window moves up from it)
        self._cur = np.full(n_slots, -math.inf)  # this window's largest bound per slot
        self._prev = np.full(n_slots, -math.inf)  # the window before's
        self._epoch: int | None = None
        self._settle_until = math.inf  # mission time the settling window ends
        self._budget = self.max_step_s  # seconds the offset may still move now
        self._t: float | None = None  # mission time of the last update

    def grow(self, n: int) -> None:
        """Room for `n` more slots (sensors registered later: drones by their system ids)."""
        pad = np.full(n, -math.inf)
        self._cur = np.concatenate([self._cur, pad])
        self._prev = np.concatenate([self._prev, pad])

    def ceiling(self, t_s: float) -> float:
        """The largest bound that may count now: the offset and the tolerance once settled,
        the first measurement and one window while settling (math.inf before any)."""
        if self.offset_s is None:
            return math.inf
        if t_s <= self._settle_until:
            return self.first_s + self.window_s
        return self.offset_s + self.tolerance_s

    def settling(self, t_s: float) -> bool:
        """Whether the offset is still in its settling window (or not measured yet): readings
        ahead of it then count, so a first batch that waited cannot hold it low."""
        return self.offset_s is None or t_s <= self._settle_until

    def own(self) -> np.ndarray:
        """Each slot's own offset (-inf: not heard within the last two windows)."""
        own: np.ndarray = np.maximum(self._cur, self._prev)
        return own

    def update(self, slots: np.ndarray, bounds: np.ndarray, t_s: float) -> None:
        """Take the bounds (t - t_s) of readings that passed every other check, then move the
        network's offset toward the sensors' median within the step allowed."""
        epoch = math.floor(t_s / self.window_s)
        if self._epoch is None or epoch != self._epoch:
            follows = self._epoch is not None and epoch == self._epoch + 1
            self._prev = self._cur if follows else np.full_like(self._cur, -math.inf)
            self._cur = np.full_like(self._cur, -math.inf)
            self._epoch = epoch
        if len(slots):
            np.maximum.at(self._cur, slots, bounds)
        own = self.own()
        heard = own[own > -math.inf]
        if not len(heard):
            return
        m = float(np.median(heard))
        self.median_s = m
        if self.offset_s is None:
            self.offset_s, self._t, self.first_s = m, t_s, m
            self._settle_until = t_s + self.window_s
            return
        dt = max(t_s - (self._t if self._t is not None else t_s), 0.0)
        self._t = max(t_s, self._t if self._t is not None else t_s)
        if t_s <= self._settle_until:  # a first batch that waited: up, by one window at most
            self.offset_s = min(max(m, self.offset_s), self.first_s + self.window_s)
            return
        self._budget = min(self.max_step_s, self._budget + dt * self.max_step_s / 60.0)
        move = min(max(m - self.offset_s, -self._budget), self._budget)
        self._budget -= abs(move)
        self.offset_s += move

    def disagrees(self, slots: np.ndarray) -> np.ndarray:
        """True where a registered slot's own offset is farther than the tolerance from the
        median (-1 slots, unregistered, never)."""
        out = np.zeros(len(slots), dtype=bool)
        if self.median_s is None:
            return out
        known = slots >= 0
        own = self.own()[slots[known]]
        out[known] = (own > -math.inf) & (np.abs(own - self.median_s) > self.tolerance_s)
        return out
