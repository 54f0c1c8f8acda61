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
it. A reading's mission time is ``min(t - o, t_s)`` (within the tolerance ahead of now counts as
now). So a Unix-time gateway and a simulated-seconds gateway give the same mission times, hence the
same estimate. Gateways are assumed to keep a steady
clock (drift well below the tolerance over a mission).
"""

from __future__ import annotations

import math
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
        self._last_layout: tuple[bytes, list[bool]] | None = None  # positions -> inside, last batch

    def check(self, readings: Iterable[object], t_s: float) -> Checked:
        """Validate a batch received by mission time ``t_s``; never raises on bad readings."""
        from cropduster.sensors import Reading  # sensors re-exports this module: import when used

        out = Checked()
        items = list(readings)
        finite = [r for r in items if type(r) is Reading or self._finite(r)]  # a Reading checked itself
        t = np.array([float(r.t) for r in finite])
        if self.offset_s is None and finite:
            self.offset_s = float(np.median(t)) - t_s
        limit = t_s + (self.offset_s or 0.0) + self.tolerance_s
        inside = np.asarray(self._inside(finite), dtype=bool)
        timely = inside & (t <= limit)
        newest = max(self.newest_s, float(t[timely].max(initial=-math.inf)))
        value = np.array([float(r.value) for r in finite])
        # the first failing check names the reason; duplicate/out-of-order need the loop below
        early = np.select([~inside, t > limit, t < newest - self.max_age_s,
                           value < -3.0 * self.noise_std], ["outside", "future", "stale", "negative"], "")
        pos = {id(r): k for k, r in enumerate(finite)}
        last, counts = self._last, self.counts
        for r in items:
            k = pos.get(id(r))
            if k is None:
                reason = "non-finite"
            else:
                reason = early[k]
                tk = t[k]
                before = last.get(r.sensor)
                if reason in ("", "negative") and before is not None and tk <= before:
                    reason = "duplicate" if tk == before else "out-of-order"
            if reason:
                out.rejected.append((r, reason))
                counts[reason] += 1
                continue
            tk = float(tk)
            last[r.sensor] = tk
            out.accepted.append(r if type(r) is Reading else Reading(r.sensor, tk, float(r.x_m),
                                                                     float(r.y_m), float(r.value)))
            out.t_mission_s.append(min(tk - self.offset_s, t_s))
        counts["accepted"] += len(out.accepted)
        self.newest_s = max([self.newest_s, *(r.t for r in out.accepted)])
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
        xy = np.array([[float(r.x_m), float(r.y_m)] for r in finite])
        key = xy.tobytes()
        if self._last_layout is None or self._last_layout[0] != key:  # static sensors: computed once
            inside = shapely.covers(self._polygon, shapely.points(xy)).tolist()
            self._last_layout = (key, inside)
        return self._last_layout[1]
