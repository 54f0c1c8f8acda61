"""The product's label held on what the pumps gave, not on what the planner meant to give.

The controller caps each rate so that a tick plus the pump's latency at it keeps every node of
its dose map at the label (cropduster/dose_guard.py, measured). A planner that falls behind
keeps each rate on longer than a tick, so this watch lays into that same map what each pump
really gave: its acknowledged level (or a higher one sent and not yet acknowledged) for the
mission seconds it held, along the track its drone flew (the disc counted wider by the distance
max_speed covers in TELEMETRY_AGE_S, the age of a position), at every watchdog check and every
tick; and it turns a pump down (to the highest level that fits, off at worst) when another
horizon at its level, beside every other running pump's horizon, would take a node past the
label, the horizon being the longest of the last
checks' gaps plus the longest of the last pump commands' ways (at least PUMP_LATENCY_S): a
loaded machine checks and commands later
(docs/reference.md, "Physical units": product.rate_l_ha).
"""

from __future__ import annotations

from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from cropduster.dose_guard import DoseGuard
from cropduster.safety import PUMP_LATENCY_S
from cropduster.service.drone import Drone

__all__ = ["LabelWatch", "TELEMETRY_AGE_S"]

TELEMETRY_AGE_S = 0.2  # a position is this old at most when read (GLOBAL_POSITION_INT at 5 Hz)
GAPS_KEPT = 50  # the horizon follows the longest of this many recent gaps between checks


@dataclass
class _Last:
    """A drone at its latest check: mission time, position (local m) and pump level."""

    t_s: float
    xy_m: np.ndarray
    level: float


class LabelWatch:
    """Each pump's measured dose in the controller's (measured) `DoseGuard`, and the verdict on
    whether it may keep spraying (the module doc)."""

    def __init__(
        self,
        dose: DoseGuard,
        to_model: Callable[[np.ndarray], np.ndarray],
        clock: Callable[[], float],
        *,
        max_rate: float,
        time_scale_s: float,
        max_speed_m_s: float,
        scale_m: float,
        period_s: float,
    ) -> None:
        self.dose = dose
        self.to_model = to_model
        self.clock = clock
        self.max_rate = float(max_rate)
        self.ts = float(time_scale_s)
        self.max_speed_m_s = float(max_speed_m_s)
        self.scale_m = float(scale_m)
        self.period_s = float(period_s)  # the controller's tick (mission s)
        self.slack_model = self.max_speed_m_s * TELEMETRY_AGE_S / self.scale_m
        self._last: dict[int, _Last] = {}
        self._gaps: deque[float] = deque(maxlen=GAPS_KEPT)
        self._lats: deque[float] = deque(maxlen=GAPS_KEPT)  # pump commands' way: want to ack (s)
        self._since: dict[int, float] = {}  # drone -> when its pump's wanted level was first unacked
        self._unacked: dict[int, float] = {}  # drone -> the highest level wanted since then
        # drone -> what its running pump adds in a horizon (rows, cols, dose), and their sum
        self._ahead: dict[int, tuple[slice, slice, np.ndarray]] = {}
        self._ahead_sum = np.zeros_like(dose.dose)
        self.cuts = 0  # pumps turned off at the label

    @classmethod
    def of(cls, ctrl: Any, clock: Callable[[], float]) -> LabelWatch | None:
        """The watch for a Controller whose safety layer counts the label as measured; None
        without a label (or when it counts as planned)."""
        safety = ctrl.safety
        dose = safety.dose
        if dose is None or not dose.measured:
            return None
        m = ctrl.mission
        return cls(
            dose,
            safety.to_model,
            clock,
            max_rate=float(m.vehicles.spray_max_rate),
            time_scale_s=float(m.field.time_scale_s),
            max_speed_m_s=float(m.vehicles.max_speed_m_s),
            scale_m=float(m.field.scale_m),
            period_s=float(ctrl.period_s),
        )

    @property
    def horizon_s(self) -> float:
        """How long (mission s) a pump left on now may run before a check turns it off: the
        longest recent gap between checks plus the longest recent pump command's way (at least
        PUMP_LATENCY_S)."""
        gap = max(self._gaps) if self._gaps else 0.0
        return gap + max([PUMP_LATENCY_S, *self._lats])

    def level(self, d: Drone) -> float:
        """The highest level drone `d`'s pump may run at: acknowledged, or wanted and sent since
        (a command cancelled in flight, by a pump-off, may still have been obeyed)."""
        return max(float(d.link.state.spray_rate), self._unacked.get(d.index, 0.0))

    def update(self, d: Drone) -> None:
        """Lay what drone `d`'s pump gave since its last check (the higher of its levels then and
        now, `level`, for the time between) into the dose map, and time its pump commands
        (wanted until acknowledged)."""
        s = d.link.state
        now = float(self.clock())
        if d.unsure or d.want_rate != s.spray_rate:
            self._since.setdefault(d.index, now)
            self._unacked[d.index] = max(self._unacked.get(d.index, 0.0), float(d.want_rate))
        else:
            self._unacked.pop(d.index, None)
            if (t0 := self._since.pop(d.index, None)) is not None:
                self._lats.append(now - t0)
        level = self.level(d)
        if s.x_m is None or s.y_m is None:
            return
        xy = np.array([s.x_m, s.y_m], dtype=float)
        last = self._last.get(d.index)
        if last is not None and now > last.t_s:
            self._gaps.append(now - last.t_s)
            rate = max(last.level, level) * self.max_rate
            a, b = self.to_model(last.xy_m)[0], self.to_model(xy)[0]
            self.dose.record_measured(a, b, rate, (now - last.t_s) / self.ts, self.slack_model)
        if last is None or now >= last.t_s:
            self._last[d.index] = _Last(now, xy, level)
        # the tick judges its rates for its period and this horizon: what it allows, the watch
        # does not cut before the next tick is due
        self.dose.dwell_model = (self.period_s + self.horizon_s) / self.ts

    def most(self, d: Drone, wanted: float = 0.0) -> float:
        """The highest pump level (0..1) drone `d` may hold for the horizon, with every other
        pump's own horizon ahead of it, keeping every node at the label (on the map as `update`
        last laid it); its pump's own horizon ahead is then counted at the highest of its wanted
        level, `wanted` (a level about to be asked) and `level`, what it may still run at until a
        lower level is acknowledged."""
        s = d.link.state
        level = max(float(d.want_rate), float(wanted), self.level(d))
        self._drop(d.index)
        if level <= 0 or s.x_m is None or s.y_m is None:
            return 1.0
        horizon = self.horizon_s
        reach = self.slack_model + self.max_speed_m_s * horizon / self.scale_m
        xy = self.to_model(np.array([s.x_m, s.y_m], dtype=float))[0]
        rows, cols, unit = self.dose.projected(xy, self.max_rate, horizon / self.ts, reach)
        room = self.dose.max_dose - self.dose.dose[rows, cols] - self._ahead_sum[rows, cols]
        hit = unit > 0
        most = float(np.min(np.maximum(room[hit], 0.0) / unit[hit])) if np.any(hit) else 1.0
        most = min(max(most, 0.0), 1.0)
        add = unit * level
        self._ahead[d.index] = (rows, cols, add)
        self._ahead_sum[rows, cols] += add
        return most

    def _drop(self, i: int) -> None:
        """Forget drone `i`'s horizon ahead (taken out of the sum)."""
        old = self._ahead.pop(i, None)
        if old is not None:
            rows, cols, add = old
            self._ahead_sum[rows, cols] -= add
