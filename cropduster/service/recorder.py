"""The flight's record, kept as py-pde's trackers keep a simulation's: `start` before the first
tick, `record` at each tick, `finish` at the end. It owns the run directory's decisions.jsonl
(one line per tick, keyed on the tick's mission time) and summary.json, the amount series of
total.png and the estimate frames of snapshots.png and field.gif.
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from typing import Any

import numpy as np

from cropduster.control import Controller
from cropduster.controller_io import Commands, Observations
from cropduster.service.rundir import RunDirectory, decision_record

__all__ = ["FRAMES", "Frame", "Recorder", "estimate_summary"]

log = logging.getLogger(__name__)

FRAMES = 60  # estimate frames over the flight (the figures' snapshots and animation)
Frame = tuple[float, np.ndarray, np.ndarray, np.ndarray, np.ndarray]  # t, points, values, drones, goals


def estimate_summary(ctrl: Controller, area_model: float) -> dict[str, float]:
    """The estimate in a few numbers: points, sum, max, and the estimated pest amount (model
    units: the estimator's own integral, or the mean reading x the field's area)."""
    pts, vals = ctrl.density.density()
    est = getattr(ctrl.density, "estimator", None)
    if not len(vals):
        return {"points": 0, "sum": 0.0, "max": 0.0, "amount": 0.0}
    amount = float(est.amount()) if est is not None else float(np.mean(vals)) * area_model
    return {"points": len(vals), "sum": float(np.sum(vals)), "max": float(np.max(vals)), "amount": amount}


class Recorder:
    """Decisions, series and frames of one flight, written to `run` as they come."""

    def __init__(self, run: RunDirectory) -> None:
        self.run = run
        self.lags: list[float] = []  # per tick: mission seconds it started after its time
        self.series: dict[str, list[float]] = {"t": [], "total": [], "amount_estimate": []}
        self.frames: list[Frame] = []
        self._frame_times: list[float] = []
        self._next_frame = 0
        self._period_s = 0.0
        # called after each tick's decisions line: (t_s, the line's record, the observations)
        self.listeners: list[Callable[[float, dict[str, Any], Observations], None]] = []

    def start(self, duration_s: float, period_s: float) -> None:
        """Before the first tick: the frames' times over `duration_s`, ticks every `period_s`."""
        self._frame_times = list(np.linspace(0.0, duration_s, FRAMES + 1)[1:])
        self._next_frame = 0
        self._period_s = float(period_s)

    def record(
        self,
        t_s: float,
        cmd: Commands,
        obs: Observations,
        ctrl: Controller,
        estimate: dict[str, float],
        interventions: list[dict[str, Any]],
    ) -> None:
        """One tick: its decisions line (with the service's own `interventions`), the series
        point when it read readings, and the estimate frame when one is due."""
        rec = decision_record(cmd, estimate)
        if interventions:
            rec.setdefault("interventions", []).extend(interventions)
        self.run.decision(rec)
        for listener in self.listeners:
            try:
                listener(t_s, rec, obs)
            except Exception:  # a watcher (the live map) never stops the flight
                log.exception("a tick listener failed at t = %.1f s", t_s)
        if len(obs.readings):
            self.series["t"].append(t_s)
            self.series["total"].append(estimate["sum"])
            self.series["amount_estimate"].append(estimate["amount"])
        while (
            self._next_frame < len(self._frame_times)
            and t_s >= self._frame_times[self._next_frame] - self._period_s / 2
        ):
            pts, vals = ctrl.density.density()
            self.frames.append(
                (t_s, np.array(pts), np.array(vals), obs.positions_m.copy(), cmd.goals_m.copy())
            )
            self._next_frame += 1

    @property
    def ticks(self) -> int:
        """Ticks recorded so far (lines in decisions.jsonl)."""
        return self.run.counts["decisions"]

    def finish(self, summary: dict[str, Any]) -> None:
        """At the end: summary.json, then every stream of the run directory closed."""
        self.run.summary(summary)
        self.run.close()
