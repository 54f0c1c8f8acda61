"""Reading validation: every ground-sensor reading accepted or rejected with a reason, counted.

A reading is rejected (checks in this order, the first that fails names the reason) when it is

* ``non-finite``   -- t, x_m, y_m or value is NaN/inf, or not a number at all;
* ``outside``      -- its position is outside the field polygon;
* ``future``       -- stamped later than now (mission clock) by more than ``sensors.clock_tolerance_s``;
* ``stale``        -- older than ``sensors.max_age_s`` behind the newest reading seen;
* ``duplicate``    -- same sensor, same t as its last accepted reading;
* ``out-of-order`` -- older than its sensor's last accepted reading;
* ``negative``     -- value < -3 * ``sensors.noise_std`` (noise cannot explain it);
* ``too-large``    -- value > ``sensors.max_value`` (when the mission sets one). Its reason carries
  the numbers: ``too-large: reading.value = 1000000.0 > sensors.max_value = 50``; it is counted
  as ``too-large``.

Clock rule (the one rule: the service and the estimator both validate through this class).
A reading's ``t`` is on the sensor network's clock: the emulator's simulated seconds, or Unix time
from a real gateway. Both differ from the mission clock by a constant offset
``o = t_sensor - t_mission``, measured from the readings themselves. A reading never arrives before
it was taken, so each reading received by mission time ``t_s`` bounds the offset from below,
``o >= t - t_s``, and any delay on the way (a busy loop, a slow radio) only lowers that bound. Per
sensor, the validator keeps the largest bound seen (its least-delayed reading); the offset is the
median of those bounds over the sensors heard (finite readings inside the field). So a batch that
waited cannot bias it (the max per sensor), and a minority of sensors with wrong clocks cannot
drag it, however small the batches (the median over sensors, not over one batch): their readings
are refused as ``future``. The offset only grows, toward the network's least-delayed figure. A
reading's mission time is ``min(t - o, t_s)`` (within the tolerance ahead of now counts as now).
So a Unix-time gateway and a simulated-seconds gateway give the same mission times, hence the same
estimate. Gateways are assumed to keep a steady clock (drift well below the tolerance over a
mission).
"""

from __future__ import annotations

import math
from collections import Counter
from collections.abc import Iterable
from dataclasses import dataclass, field

import numpy as np
import shapely

from cropduster.config import Mission
from cropduster.readings import Reading, ReadingBatch

__all__ = ["REJECT_REASONS", "Checked", "ReadingValidator"]

REJECT_REASONS = ("non-finite", "outside", "future", "stale", "duplicate", "out-of-order", "negative",
                  "too-large")
_VALUE_CHECKS = ("", "negative", "too-large")  # a sensor's repeat is named before its value


def _finite_number(v: object) -> bool:
    number = isinstance(v, int | float | np.integer | np.floating) and not isinstance(v, bool)
    return number and math.isfinite(float(v))


@dataclass
class Checked:
    """One batch after validation: the accepted readings as arrays (positions in local metres,
    values, mission times in s), the rejected ones with their reasons (nothing dropped silently)."""

    positions_m: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))
    values: np.ndarray = field(default_factory=lambda: np.zeros(0))
    t_mission_s: list[float] = field(default_factory=list)
    rejected: list[tuple[object, str]] = field(default_factory=list)
    _accepted: list = field(default_factory=list, repr=False)  # Readings, or (sensor, t) of a batch

    @property
    def accepted(self) -> list[Reading]:
        """The accepted readings as Reading objects (built on demand for a ReadingBatch)."""
        return [a if isinstance(a, Reading) else Reading(a[0], a[1], float(x), float(y), float(v))
                for a, (x, y), v in zip(self._accepted, self.positions_m, self.values, strict=True)]

    def __len__(self) -> int:
        return len(self.values)


class ReadingValidator:
    """Stateful validator of one sensor network's readings against one mission (see module doc)."""

    def __init__(self, mission: Mission) -> None:
        s = mission.sensors
        self.noise_std = float(s.noise_std)
        self.max_age_s = float(s.max_age_s)
        self.tolerance_s = float(s.clock_tolerance_s)
        self.max_value = math.inf if s.max_value is None else float(s.max_value)
        self._polygon = mission.field.polygon.buffer(1e-9 * max(1.0, mission.field.scale_m))
        shapely.prepare(self._polygon)
        self.offset_s: float | None = None  # sensor clock - mission clock, once measured
        self._bounds: dict[int | str, float] = {}  # sensor -> largest (t - received) seen
        self.newest_s = -math.inf  # newest accepted reading, sensor clock
        self._last: dict[int | str, float] = {}  # sensor -> t of its last accepted reading
        self.counts: Counter[str] = Counter()  # "accepted" and every reject reason
        self._last_layout: tuple[bytes, list[bool]] | None = None  # positions -> inside, last batch

    def check(self, readings: Iterable[object], t_s: float) -> Checked:
        """Validate a batch received by mission time ``t_s``; never raises on bad readings.
        A ``cropduster.readings.ReadingBatch`` is checked as arrays (the fast path)."""
        if isinstance(readings, ReadingBatch):
            items: list = list(readings.sensors)
            n = len(items)
            t = np.full(n, readings.t)
            xy = np.array(readings.positions_m, dtype=float).reshape(-1, 2)
            value = np.array(readings.values, dtype=float)
            finite = np.isfinite(xy).all(axis=1) & np.isfinite(value)
            sensors = items
        else:
            items = list(readings)
            n = len(items)
            finite = np.array([type(r) is Reading or self._finite(r) for r in items], dtype=bool)
            rows = [(float(r.t), float(r.x_m), float(r.y_m), float(r.value)) if ok else (0.0,) * 4
                    for r, ok in zip(items, finite, strict=True)]
            arr = np.array(rows, dtype=float).reshape(-1, 4)
            t, xy, value = arr[:, 0], arr[:, 1:3], arr[:, 3]
            sensors = [r.sensor if ok else None for r, ok in zip(items, finite, strict=True)]
        inside = np.zeros(n, dtype=bool)
        inside[finite] = self._inside(xy[finite])
        self._measure_offset(sensors, t, inside, t_s)
        limit = t_s + (self.offset_s or 0.0) + self.tolerance_s
        timely = inside & (t <= limit)
        newest = max(self.newest_s, float(t[timely].max(initial=-math.inf)))
        # the first failing check names the reason; duplicate/out-of-order need the loop below
        early = np.select([~finite, ~inside, t > limit, t < newest - self.max_age_s,
                           value < -3.0 * self.noise_std, value > self.max_value],
                          ["non-finite", "outside", "future", "stale", "negative", "too-large"],
                          "").tolist()
        batch = isinstance(readings, ReadingBatch)
        last, counts = self._last, self.counts
        keep, rejected = [], []
        tl = t.tolist()
        for k in range(n):
            reason = early[k]
            if reason in _VALUE_CHECKS:
                before = last.get(sensors[k])
                if before is not None and tl[k] <= before:
                    reason = "duplicate" if tl[k] == before else "out-of-order"
            if reason:
                counts[reason] += 1
                what = (sensors[k], tl[k], *xy[k].tolist(), float(value[k])) if batch else items[k]
                if reason == "too-large":
                    reason = (f"too-large: reading.value = {float(value[k])!r} > sensors.max_value "
                              f"= {self.max_value:g}")
                rejected.append((what, reason))
                continue
            last[sensors[k]] = tl[k]
            keep.append(k)
        out = Checked(xy[keep], value[keep], np.minimum(t[keep] - (self.offset_s or 0.0), t_s).tolist(),
                      rejected)
        out._accepted = [items[k] if not batch and type(items[k]) is Reading else (sensors[k], tl[k])
                         for k in keep]
        counts["accepted"] += len(keep)
        if keep:
            self.newest_s = max(self.newest_s, float(t[keep].max()))
        return out

    # ------------------------------------------------------------------ helpers
    def _measure_offset(self, sensors: list, t: np.ndarray, usable: np.ndarray, t_s: float) -> None:
        """The clock rule (module doc): per-sensor largest (t - t_s), median over the sensors."""
        bounds, grew = self._bounds, False
        for k in np.flatnonzero(usable).tolist():
            b = float(t[k]) - t_s
            key = sensors[k]
            if b > bounds.get(key, -math.inf):
                bounds[key] = b
                grew = True
        if grew:
            o = float(np.median(np.fromiter(bounds.values(), float, len(bounds))))
            self.offset_s = o if self.offset_s is None else max(self.offset_s, o)

    @staticmethod
    def _finite(r: object) -> bool:
        try:
            return all(_finite_number(getattr(r, k)) for k in ("t", "x_m", "y_m", "value")) and isinstance(
                r.sensor, int | str) and not isinstance(r.sensor, bool)
        except AttributeError:
            return False

    def _inside(self, xy: np.ndarray) -> list[bool]:
        if not len(xy):
            return []
        key = xy.tobytes()
        if self._last_layout is None or self._last_layout[0] != key:  # static sensors: computed once
            inside = shapely.covers(self._polygon, shapely.points(xy)).tolist()
            self._last_layout = (key, inside)
        return self._last_layout[1]
