"""Reading validation: every ground-sensor reading accepted or rejected with a reason, counted.

A reading is rejected (checks in this order, the first that fails names the reason) when it is

* ``non-finite``   -- t, x_m, y_m or value is NaN/inf, or not a number at all;
* ``unregistered`` -- its sensor id is not in the mission's registry (cropduster.sensors.registry:
  ``sensors.registry``, or the mesh's/CSV's ids 0..N-1, and the drones' ``drone-<sysid>``);
* ``position``     -- farther than ``sensors.position_tolerance_m`` from its registered position;
* ``outside``      -- its position is outside the field polygon;
* ``future``       -- stamped later than now (mission clock) by more than ``sensors.clock_tolerance_s``;
* ``stale``        -- older than ``sensors.max_age_s`` behind the newest reading accepted;
* ``clock``        -- once the offset has settled, its sensor's own clock offset is ahead of the
  network's (the offset, or the median of the registered sensors' when higher) by more than
  ``sensors.clock_tolerance_s`` and one ``sensors.period_s`` (such a sensor, and one refused as
  ``future``, is named in ``clock_refused``);
* ``duplicate``    -- same sensor, same t as its last accepted reading;
* ``out-of-order`` -- older than its sensor's last accepted reading;
* ``negative``     -- value < -3 * ``sensors.noise_std`` (noise cannot explain it);
* ``too-large``    -- value > ``sensors.max_value`` (when the mission sets one). Its reason carries
  the numbers: ``too-large: reading.value = 1000000.0 > sensors.max_value = 50``; it is counted
  as ``too-large``.

Clock rule (the one rule: the service and the estimator both validate through this class).
A reading's ``t`` is on the sensor network's clock: the emulator's simulated seconds, or Unix time
from a real gateway. Both differ from the mission clock by an offset ``o = t_sensor - t_mission``,
measured from the readings themselves. A reading never arrives before it was taken, so each
reading received by mission time ``t_s`` bounds the offset from below, ``o >= t - t_s``, and any
delay on the way only lowers that bound. Only readings of registered sensors that pass every
other check (registered, at their position, inside the field, a believable value) count, and
a reading ahead of the offset by more than the tolerance counts as that far ahead only (while
the offset settles, in its first ``sensors.max_age_s``, as that far above the first
measurement): each
sensor's own offset is its largest recent bound, the network's follows the median of those at
most ``sensors.max_clock_step_s`` per minute, down only as far as the highest median of the
last window, and back up to the highest offset it held at once (a delay that ended;
cropduster.sensors.clock). So ids nobody registered cannot move it at all, a
minority of sensors cannot drag it (they are refused as ``clock``), even all of them together
move it by one step a minute, and a gateway's backlog (delayed readings) neither drags it down
nor makes its sensors ``clock``: its readings are accepted, or ``stale`` once older than
``sensors.max_age_s``. A reading's mission time is
``min(t - o, t_s)`` (within the tolerance ahead of now counts as now), so a Unix-time gateway and
a simulated-seconds gateway give the same mission times, hence the same estimate.

Per-sensor state (the clock bounds, the last accepted t, the gaps) exists only for registered
sensors: a flood of invented ids costs no memory.

Gaps (``count_gaps``): a registered sensor heard at t after t' > 1.5 sensor periods earlier
(every finite reading counts as heard, accepted or not) missed round((t - t') / period) - 1
samples, lost before they reached us; the total is ``missed``.

A batch's accepted readings leave as arrays (`Checked.on_mission_clock`: a ReadingBatch at
their mission times), the one form they keep on their way to the estimate.
"""

from __future__ import annotations

import math
from collections import Counter
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import shapely

from cropduster.config import Mission
from cropduster.errors import ConfigError
from cropduster.sensors.clock import ClockOffset
from cropduster.sensors.readings import Reading, ReadingBatch
from cropduster.sensors.registry import SensorRegistry, registry_for

__all__ = ["REJECT_REASONS", "Checked", "ReadingValidator"]

REJECT_REASONS = (
    "non-finite",
    "outside",
    "future",
    "stale",
    "duplicate",
    "out-of-order",
    "negative",
    "too-large",
    "unregistered",
    "position",
    "clock",
)
# a reading's verdict as a code: 0 accepted, k the k-th reason of REJECT_REASONS
(
    NON_FINITE,
    OUTSIDE,
    FUTURE,
    STALE,
    DUPLICATE,
    OUT_OF_ORDER,
    NEGATIVE,
    TOO_LARGE,
    UNREGISTERED,
    POSITION,
    CLOCK,
) = range(1, len(REJECT_REASONS) + 1)
_REASON = ("", *REJECT_REASONS)


def _finite_number(v: object) -> bool:
    """A real number (not a bool) that is finite."""
    if isinstance(v, bool) or not isinstance(v, int | float | np.integer | np.floating):
        return False
    return math.isfinite(float(v))


@dataclass
class Checked:
    """One batch after validation: the accepted readings as arrays (positions in local metres,
    values, mission times in s), the rejected ones with their reasons (nothing dropped silently)."""

    positions_m: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))
    values: np.ndarray = field(default_factory=lambda: np.zeros(0))
    t_mission_s: list[float] = field(default_factory=list)
    rejected: list[tuple[object, str]] = field(default_factory=list)
    # per accepted reading: the Reading itself, or its sensor id (a ReadingBatch's, or a reading
    # object of another type) with its sensor-clock time in _t
    _ids: Sequence[Reading | int | str] = field(default=(), repr=False)
    _t: Sequence[float] | np.ndarray = field(default=(), repr=False)

    @property
    def accepted(self) -> list[Reading]:
        """The accepted readings as Reading objects (built on demand for a ReadingBatch)."""
        t = np.asarray(self._t, dtype=float).tolist()
        return [
            a if isinstance(a, Reading) else Reading(a, tk, x, y, v)  # _ids holds exact Readings
            for a, tk, (x, y), v in zip(
                self._ids, t, self.positions_m.tolist(), self.values.tolist(), strict=True
            )
        ]

    def __len__(self) -> int:
        return len(self.values)

    def on_mission_clock(self) -> ReadingBatch:
        """The accepted readings at their mission times, as arrays (no Reading is built)."""
        ids = tuple(a.sensor if isinstance(a, Reading) else a for a in self._ids)
        t = np.asarray(self.t_mission_s, dtype=float)
        return ReadingBatch(float(t.max()) if len(t) else 0.0, ids, self.positions_m, self.values, t)


class ReadingValidator:
    """Stateful validator of one sensor network's readings against one mission (see module doc).

    A batch is checked as arrays; the per-sensor state lives in arrays indexed by the sensor's
    slot in the registry, so a batch costs a few array operations whatever its size, plus a
    Python step per rejected reading (and, only when one sensor appears twice in a batch, per
    reading: its readings are then taken in order)."""

    def __init__(
        self, mission: Mission, *, count_gaps: bool = False, registry: SensorRegistry | None = None
    ) -> None:
        s = mission.sensors
        self.mission = mission
        self.noise_std = float(s.noise_std)
        if s.max_age_s is None or s.clock_tolerance_s is None or s.max_clock_step_s is None:
            raise ConfigError("sensors.max_age_s", s.max_age_s, "unresolved (a SensorSpec resolves it)")
        self.max_age_s = float(s.max_age_s)
        self.tolerance_s = float(s.clock_tolerance_s)
        self.max_value = math.inf if s.max_value is None else float(s.max_value)
        self._polygon = mission.field.polygon.buffer(1e-9 * max(1.0, mission.field.scale_m))
        shapely.prepare(self._polygon)
        self.registry = registry if registry is not None else registry_for(mission)
        n = len(self.registry)
        self.clock = ClockOffset(
            n, self.tolerance_s, float(s.max_clock_step_s), self.max_age_s, spread_s=float(s.period_s)
        )
        self.clock_refused: set[int | str] = set()  # sensors refused as "clock", by id
        self.newest_s = -math.inf  # newest accepted reading, sensor clock
        self.counts: Counter[str] = Counter()  # "accepted" and every reject reason
        self._last = np.full(n, math.nan)  # per slot: t of its last accepted reading (NaN: none yet)
        self._heard = np.full(n, math.nan)  # per slot: its latest t heard (count_gaps)
        self._last_layout: tuple[bytes, np.ndarray] | None = None  # positions -> inside, last batch
        self._last_ids: tuple[tuple, np.ndarray, bool] | None = None  # a batch's ids -> slots, unique
        self.period_s = float(s.period_s)
        self.count_gaps = count_gaps
        self.missed = 0  # samples that never arrived (module doc: gaps), when counting them

    @property
    def offset_s(self) -> float | None:
        """The network's clock offset (sensor clock - mission clock), once measured."""
        return self.clock.offset_s

    def register_mobile(self, ids: Iterable[str]) -> None:
        """Register more mobile sensors (the drones' own, once their system ids are known)."""
        fresh = [i for i in dict.fromkeys(ids) if i not in self.registry]
        if not fresh:
            return
        reg = self.registry
        pos = np.vstack([reg.positions_m, np.full((len(fresh), 2), math.nan)])
        self.registry = SensorRegistry((*reg.ids, *fresh), pos, reg.tolerance_m, reg.keys)
        pad = np.full(len(fresh), math.nan)
        self._last = np.concatenate([self._last, pad])
        self._heard = np.concatenate([self._heard, pad])
        self.clock.grow(len(fresh))
        self._last_ids = None

    def check(self, readings: Iterable[object], t_s: float) -> Checked:
        """Validate a batch received by mission time ``t_s``; never raises on bad readings.
        A ``cropduster.sensors.readings.ReadingBatch`` is checked as arrays (the fast path)."""
        batch = isinstance(readings, ReadingBatch)
        if isinstance(readings, ReadingBatch):
            items: list = list(readings.sensors)
            n = len(items)
            t = np.array(readings.t_each(), dtype=float)
            xy = np.array(readings.positions_m, dtype=float).reshape(-1, 2)
            value = np.array(readings.values, dtype=float)
            finite = np.isfinite(xy).all(axis=1) & np.isfinite(value) & np.isfinite(t)
            sensors = items
            slots, unique = self._batch_slots(readings.sensors)
            slots = np.where(finite, slots, -1)
        else:
            items = list(readings)
            n = len(items)
            finite = np.array([type(r) is Reading or self._finite(r) for r in items], dtype=bool)
            rows = [
                (float(r.t), float(r.x_m), float(r.y_m), float(r.value)) if ok else (0.0,) * 4
                for r, ok in zip(items, finite, strict=True)
            ]
            arr = np.array(rows, dtype=float).reshape(-1, 4)
            t, xy, value = arr[:, 0].copy(), arr[:, 1:3].copy(), arr[:, 3].copy()  # contiguous
            sensors = [r.sensor if ok else None for r, ok in zip(items, finite, strict=True)]
            slots = self.registry.slots(sensors)
            known = slots[slots >= 0]
            unique = len(np.unique(known)) == len(known)
        registered = slots >= 0
        misplaced = self.registry.misplaced(slots, xy)
        if finite.all():
            inside = self._inside(xy)
        else:
            inside = np.zeros(n, dtype=bool)
            inside[finite] = self._inside(xy[finite])
        bad_value = (value > self.max_value) | (value < -3.0 * self.noise_std)
        usable = finite & registered & ~misplaced & inside
        if self.count_gaps:
            self._gaps(slots, t, finite & registered)
        counted = np.flatnonzero(usable & ~bad_value)  # module doc: a bound counts up to the ceiling
        bounds = np.minimum(t[counted] - t_s, self.clock.ceiling(t_s))
        self.clock.update(slots[counted], bounds, t_s)
        off_clock = self.clock.disagrees(slots) & usable
        offset = self.offset_s or 0.0
        limit = t_s + offset + self.tolerance_s
        timely = usable & ~off_clock & (t <= limit)
        newest = max(self.newest_s, float(t[timely].max(initial=-math.inf)))
        # the first failing check names the reason: the later checks are written first
        code = np.zeros(n, dtype=np.int8)
        code[value > self.max_value] = TOO_LARGE
        code[value < -3.0 * self.noise_std] = NEGATIVE
        code[off_clock] = CLOCK
        code[t < newest - self.max_age_s] = STALE
        code[t > limit] = FUTURE
        code[~inside] = OUTSIDE
        code[misplaced] = POSITION
        code[~registered] = UNREGISTERED
        code[~finite] = NON_FINITE
        # a sensor's repeat (duplicate, out-of-order) is named before the value checks
        cand = np.flatnonzero((code == 0) | (code == NEGATIVE) | (code == TOO_LARGE))
        if unique:
            s = slots[cand]
            before, tc = self._last[s], t[cand]
            code[cand[before == tc]] = DUPLICATE  # NaN (no reading yet) compares False
            code[cand[before > tc]] = OUT_OF_ORDER
            ok = cand[code[cand] == 0]
            self._last[slots[ok]] = t[ok]
        else:  # one sensor twice in the batch: in order, each against the one accepted before
            last = self._last
            for k in cand.tolist():
                before = last[slots[k]]
                if t[k] <= before:
                    code[k] = DUPLICATE if t[k] == before else OUT_OF_ORDER
                elif code[k] == 0:
                    last[slots[k]] = t[k]
        named = np.flatnonzero((code == CLOCK) | (code == FUTURE) | (off_clock & usable))
        if len(named):  # named: the sensors whose clock runs ahead (their readings: clock or future)
            self.clock_refused.update(sensors[k] for k in named.tolist())
        keep = np.flatnonzero(code == 0)
        rejected = []
        counts = self.counts
        for k in np.flatnonzero(code).tolist():
            reason = _REASON[code[k]]
            counts[reason] += 1
            if batch:
                what: object = (sensors[k], float(t[k]), *xy[k].tolist(), float(value[k]))
            else:
                what = items[k]
            if reason == "too-large":
                reason = (
                    f"too-large: reading.value = {float(value[k])!r} > sensors.max_value = {self.max_value:g}"
                )
            rejected.append((what, reason))
        whole = len(keep) == n
        kept_t = t if whole else t[keep]
        out = Checked(
            xy if whole else xy[keep],
            value if whole else value[keep],
            np.minimum(kept_t - offset, t_s).tolist(),
            rejected,
        )
        if batch:
            out._ids = items if whole else [items[k] for k in keep.tolist()]
        else:
            out._ids = [items[k] if type(items[k]) is Reading else sensors[k] for k in keep.tolist()]
        out._t = kept_t
        counts["accepted"] += len(keep)
        if len(keep):
            self.newest_s = max(self.newest_s, float(kept_t.max()))
        return out

    # ------------------------------------------------------------------ helpers
    def _gaps(self, slots: np.ndarray, t: np.ndarray, heard: np.ndarray) -> None:
        """Count the samples missed before each reading heard (module doc), in batch order."""
        period, last_heard = self.period_s, self._heard
        for k in np.flatnonzero(heard).tolist():
            s, tk = slots[k], float(t[k])
            last = last_heard[s]
            if math.isnan(last) or tk > last:
                if not math.isnan(last) and tk - last > 1.5 * period:
                    self.missed += int(round((tk - last) / period)) - 1
                last_heard[s] = tk

    def _batch_slots(self, ids: tuple) -> tuple[np.ndarray, bool]:
        """A ReadingBatch's sensor ids -> registry slots (-1: unregistered), and whether each
        registered id appears once (a network sends the same ids every period: kept)."""
        cached = self._last_ids
        if cached is None or not (cached[0] is ids or cached[0] == ids):
            slots = self.registry.slots(ids)
            known = slots[slots >= 0]
            cached = (ids, slots, len(np.unique(known)) == len(known))
            self._last_ids = cached
        return cached[1], cached[2]

    @staticmethod
    def _finite(r: Any) -> bool:
        """Every numeric field of a reading-like object is finite and its sensor id valid."""
        try:
            return (
                all(_finite_number(getattr(r, k)) for k in ("t", "x_m", "y_m", "value"))
                and isinstance(r.sensor, int | str)
                and not isinstance(r.sensor, bool)
            )
        except AttributeError:
            return False

    def _inside(self, xy: np.ndarray) -> np.ndarray:
        """Which points (k, 2) lie in the field (cached for the last layout: sensors stay put)."""
        if not len(xy):
            return np.zeros(0, dtype=bool)
        key = xy.tobytes()
        if self._last_layout is None or self._last_layout[0] != key:  # static sensors: computed once
            self._last_layout = (key, shapely.covers(self._polygon, shapely.points(xy)))
        return self._last_layout[1]
