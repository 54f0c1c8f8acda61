"""The overdose guard: the pesticide laid per grid node over the run, and the largest spray that
keeps every node at a limit (``control.max_dose``, or the product label's L/ha as a dose).

Two ways to count (docs/reference.md, "Physical units"): as planned, each tick's rate for one
model step at the drone's position (``simulate``: the vehicles move in model steps), or as
measured (``measured``: the service's drones, whose pumps run until the next command arrives
however late the planner is), where `record_measured` lays what each pump really gave, its
acknowledged level for the mission seconds it held, along the track the drone flew, and a new
rate is judged for ``dwell_model`` (a tick plus the pump's latency), not one model step.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import numpy as np

from cropduster.field import Grid, Spray

__all__ = ["LABEL_RIM_M", "DoseGuard"]

# how far past its disc the as-applied map may lay a drone's deposit (cropduster.record.as_applied:
# 0.5 m fine cells for the track's points, 0.5 m for the disc's rim, at its default 2 m cells)
LABEL_RIM_M = 1.0


class DoseGuard:
    """The overdose guard: pesticide applied per grid node over the run (density units, model
    amount per model area, deposited with the field model's own footprint), and whether one
    more step of a spray would push any node above `max_dose`.

    With `cap` (the product label's rate, `of_mission`) a spray that would pass the limit is cut
    to the largest rate that keeps every node at it, instead of being refused, and the dose is
    the footprint disc's physical density (rate / (pi r^2)) at each node within the disc's
    radius + `reach_model` (below), what the as-applied map lays with vehicles.spray_pattern
    "disc", so no cell of that map passes the label; `label` says where the limit comes from in
    the interventions."""

    def __init__(
        self,
        grid: Grid,
        max_dose: float,
        radius_model: float,
        cap: bool = False,
        label: str = "",
        rim_model: float = 0.0,
    ) -> None:
        if not max_dose > 0:
            raise ValueError(f"max_dose = {max_dose!r}: must be > 0")
        self.grid = grid
        self.max_dose = float(max_dose)
        self.radius_model = float(radius_model)
        self.dose = np.zeros(grid.shape)
        self.cap = bool(cap)
        self.label = label or f"max_dose {self.max_dose:g}"
        # with `cap`, each disc is counted out to radius + reach: every point of the field has a
        # node within half the grid's diagonal, and `rim_model` more covers the record's own
        # rounding, so no point (and no as-applied cell) holds more than the nodes do
        self.reach_model = math.hypot(grid.hx, grid.hy) / 2 + float(rim_model) if cap else 0.0
        self.measured = False  # set by `measure`: the dose is what the pumps gave, not the plan
        self.dwell_model = 0.0  # measured: how long (model time) a new rate is judged to run

    @classmethod
    def of_mission(cls, mission: Any, grid: Callable[[], Grid], radius_model: float) -> DoseGuard | None:
        """The mission's guard: control.max_dose (refusing), and with a [product] its label's
        L/ha as a dose (capping; the lower limit of the two); None when it has neither."""
        from cropduster.config.product import label_dose_model

        given = mission.control.max_dose
        label = label_dose_model(mission.product, mission.field.scale_m)
        if label is None:
            return None if given is None else cls(grid(), float(given), radius_model)
        limit = label if given is None else min(label, float(given))
        text = f"label {mission.product.rate_l_ha:g} L/ha = dose {limit:.4g}"
        rim = LABEL_RIM_M / float(mission.field.scale_m)
        return cls(grid(), limit, radius_model, cap=True, label=text, rim_model=rim)

    def measure(self, dwell_model: float) -> None:
        """Count what the pumps gave (`record_measured`) instead of the plan, and judge a new
        rate for `dwell_model` (model time: a tick plus the pump's latency)."""
        if not dwell_model > 0:
            raise ValueError(f"dwell_model = {dwell_model!r}: must be > 0")
        self.measured = True
        self.dwell_model = float(dwell_model)

    def capped(self, positions_model: np.ndarray, rates: np.ndarray, dt: float) -> np.ndarray:
        """Per vehicle (in index order, each seeing the deposits of those before it): the largest
        rate up to `rates[i]` for `dt` (model time) that keeps every node at or below max_dose."""
        pos = np.asarray(positions_model, dtype=float).reshape(-1, 2)
        r = np.array(rates, dtype=float).reshape(-1)
        tentative = self.dose.copy()
        for i in np.flatnonzero(r > 0):
            rows, cols, unit = self._deposit(pos[i], 1.0, dt)
            room = self.max_dose - tentative[rows, cols]
            hit = unit > 0
            most = float(np.min(np.maximum(room[hit], 0.0) / unit[hit])) if np.any(hit) else math.inf
            r[i] = min(r[i], most * (1.0 - 1e-9))
            tentative[rows, cols] += r[i] * unit
        return r

    def _deposit(
        self, xy_model: np.ndarray, rate: float, dt: float, grow: float = 0.0
    ) -> tuple[slice, slice, np.ndarray]:
        """Where one step of this spray deposits and how much: (rows, cols, dose there); `grow`
        (model length) widens the counted disc, for a deposit laid along a track."""
        radius = self.radius_model + self.reach_model + grow
        s = Spray(position=(float(xy_model[0]), float(xy_model[1])), rate=rate, radius=radius)
        rows, cols, values = s.patch(self.grid)
        if self.cap and self.radius_model > 0:  # the label: the disc's own density, counted wide
            values = (values > 0) / (math.pi * self.radius_model**2)
        return rows, cols, rate * dt * values

    def allowed(self, positions_model: np.ndarray, rates: np.ndarray, dt: float) -> np.ndarray:
        """Per vehicle (in index order, each seeing the deposits of those before it): may it
        spray `rates[i]` for `dt` (model time) without any node exceeding max_dose? (A deposit
        is never negative, so only the nodes it touches can newly cross the limit.)"""
        pos = np.asarray(positions_model, dtype=float).reshape(-1, 2)
        r = np.asarray(rates, dtype=float).reshape(-1)
        ok = np.ones(len(r), dtype=bool)
        tentative = self.dose.copy()
        peak = float(np.max(tentative))
        for i in np.flatnonzero(r > 0):
            rows, cols, add = self._deposit(pos[i], float(r[i]), dt)
            after = tentative[rows, cols] + add
            if max(peak, float(np.max(after))) > self.max_dose:
                ok[i] = False
            else:
                tentative[rows, cols] = after
                peak = max(peak, float(np.max(after)))
        return ok

    def record(self, positions_model: np.ndarray, rates: np.ndarray, dt: float) -> None:
        """Add what these sprays deposit over dt to the dose map."""
        pos = np.asarray(positions_model, dtype=float).reshape(-1, 2)
        for i, r in enumerate(np.asarray(rates, dtype=float).reshape(-1)):
            if r > 0:
                rows, cols, add = self._deposit(pos[i], float(r), dt)
                self.dose[rows, cols] += add

    def record_measured(
        self, a_model: np.ndarray, b_model: np.ndarray, rate: float, dt: float, slack: float = 0.0
    ) -> None:
        """Add what one pump gave at `rate` for `dt` (model time) while its drone flew from `a` to
        `b` (model units): the disc at the track's midpoint, counted half the track plus `slack`
        (model length: how far the positions may be off) wider, so every node a disc on the
        track reached counts all of it."""
        if not (rate > 0 and dt > 0):
            return
        a, b = np.asarray(a_model, dtype=float), np.asarray(b_model, dtype=float)
        grow = float(np.hypot(*(b - a))) / 2 + float(slack)
        rows, cols, add = self._deposit((a + b) / 2, float(rate), float(dt), grow)
        self.dose[rows, cols] += add

    def projected(
        self, xy_model: np.ndarray, rate: float, dt: float, reach: float = 0.0
    ) -> tuple[slice, slice, np.ndarray]:
        """What `rate` for another `dt` (model time) from `xy_model` would add: (rows, cols,
        dose there), counted on every node within the disc grown by `reach` (model length:
        where the drone may get meanwhile)."""
        return self._deposit(np.asarray(xy_model, dtype=float), float(rate), float(dt), reach)
