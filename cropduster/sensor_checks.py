"""Reading validation: every ground-sensor reading accepted or rejected with a reason, counted.

A reading is rejected (checks in this order, the first that fails names the reason) when it is

* ``non-finite``   -- t, x_m, y_m or value is NaN/inf, or not a number at all;
* ``outside``      -- its position is outside the field polygon;
* ``future``       -- stamped later than now (mission clock) by more than ``sensors.clock_tolerance_s``;
* ``stale``        -- older than ``sensors.max_age_s`` behind the newest reading seen;
* ``duplicate``    -- same sensor, same t as its last accepted reading;
* ``out-of-order`` -- older than its sensor's last accepted reading;
* ``negative``     -- value < -3 * ``sensors.noise_std`` (noise cannot explain it).

Clock rule. A reading's ``t`` is on the sensor network's clock: the emulator's simulated seconds, or
Unix time from a real gateway. Both differ from the mission clock by a constant offset
``o = t_sensor - t_mission``, which is measured from the readings themselves: at the first update that
carries finite readings, ``o = median(t of that batch) - t_s`` (the batch is taken as "now"; the median
ignores a few wrongly stamped readings), and it stays fixed: one sensor with a fast clock cannot drag
it. A reading's mission time is ``min(t - o, t_s)`` (within the tolerance ahead of now counts as now). So a Unix-time gateway and a simulated-seconds
gateway give the same mission times, hence the same estimate. Gateways are assumed to keep a steady
clock (drift well below the tolerance over a mission).
"""

from __future__ import annotations

import math
import statistics
from collections import Counter
from collections.abc import Iterable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np
import shapely

from cropduster.config import Mission

if TYPE_CHECKING:
    from cropduster.sensors import Reading

__all__ = ["REJECT_REASONS", "Checked", "ReadingValidator"]

REJECT_REASONS = ("non-finite", "outside", "future", "stale", "duplicate", "out-of-order", "negative")


def _finite_number(v: object) -> bool:
    number = isinstance(v, int | float | np.integer | np.floating) and not isinstance(v, bool)
    return number and math.isfinite(float(v))


@dataclass
class Checked:
    """One batch after validation: accepted readings with their mission times (s), rejected ones
    with their reasons (nothing is dropped silently)."""

    accepted: list[Reading] = field(default_factory=list)
    t_mission_s: list[float] = field(default_factory=list)
    rejected: list[tuple[object, str]] = field(default_factory=list)


class ReadingValidator:
    """Stateful validator of one sensor network's readings against one mission (see module doc)."""

    def __init__(self, mission: Mission) -> None:
        s = mission.sensors
        self.noise_std = float(s.noise_std)
        self.max_age_s = float(s.max_age_s)
        self.tolerance_s = float(s.clock_tolerance_s)
        self._polygon = mission.field.polygon.buffer(1e-9 * max(1.0, mission.field.scale_m))
        shapely.prepare(self._polygon)
        self.offset_s: float | None = None  # sensor clock - mission clock, once measured
        self.newest_s = -math.inf  # newest accepted reading, sensor clock
        self._last: dict[int | str, float] = {}  # sensor -> t of its last accepted reading
        self.counts: Counter[str] = Counter()  # "accepted" and every reject reason

    def check(self, readings: Iterable[object], t_s: float) -> Checked:
        """Validate a batch received by mission time ``t_s``; never raises on bad readings."""
        from cropduster.sensors import Reading  # sensors re-exports this module: import when used

        out = Checked()
        items = list(readings)
        finite = [r for r in items if self._finite(r)]
        if self.offset_s is None and finite:
            self.offset_s = statistics.median(float(r.t) for r in finite) - t_s
        inside = self._inside(finite)
        now_sensor = t_s + (self.offset_s or 0.0)
        ok_time = [r for r, ins in zip(finite, inside, strict=True)
                   if ins and float(r.t) <= now_sensor + self.tolerance_s]
        newest = max([self.newest_s, *(float(r.t) for r in ok_time)])
        where = dict(zip(map(id, finite), inside, strict=True))
        for r in items:
            reason = self._reason(r, where, now_sensor, newest)
            if reason is not None:
                out.rejected.append((r, reason))
                self.counts[reason] += 1
                continue
            t = float(r.t)
            self._last[r.sensor] = t
            self.newest_s = max(self.newest_s, t)
            out.accepted.append(r if isinstance(r, Reading) else Reading(r.sensor, t, float(r.x_m),
                                                                          float(r.y_m), float(r.value)))
            out.t_mission_s.append(min(t - self.offset_s, t_s))
            self.counts["accepted"] += 1
        return out

    # ------------------------------------------------------------------ helpers
    @staticmethod
    def _finite(r: object) -> bool:
        try:
            return all(_finite_number(getattr(r, k)) for k in ("t", "x_m", "y_m", "value")) and isinstance(
                r.sensor, int | str) and not isinstance(r.sensor, bool)
        except AttributeError:
            return False

    def _inside(self, finite: list) -> list[bool]:
        if not finite:
            return []
        pts = shapely.points(np.array([[float(r.x_m), float(r.y_m)] for r in finite]))
        return [bool(b) for b in shapely.covers(self._polygon, pts)]

    def _reason(self, r: object, inside: dict[int, bool], now_sensor: float, newest: float) -> str | None:
        if id(r) not in inside:
            return "non-finite"
        if not inside[id(r)]:
            return "outside"
        t = float(r.t)
        if t > now_sensor + self.tolerance_s:
            return "future"
        if t < newest - self.max_age_s:
            return "stale"
        last = self._last.get(r.sensor)
        if last is not None and t == last:
            return "duplicate"
        if last is not None and t < last:
            return "out-of-order"
        if float(r.value) < -3.0 * self.noise_std:
            return "negative"
        return None
