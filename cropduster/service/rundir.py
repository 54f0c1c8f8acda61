"""The service's run directory, written incrementally and flushed line by line, so that a killed
service leaves logs readable up to its last second.

- ``readings.csv``: every reading the ingest saw, accepted or rejected with the reason
  (validator reasons of cropduster.sensors.checks, ``malformed: ...`` for a datagram that does
  not parse, ``overflow`` for one the bounded queue had no room for);
- ``decisions.jsonl``: one JSON object per controller tick, keyed on the tick's mission time
  (never wall time), so the same readings give the same bytes;
- ``summary.json`` at the end (the vehicles' ``vehicle-<sysid>.tlog`` are the links' own).
"""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path
from typing import Any

import numpy as np

from cropduster.controller_io import Commands
from cropduster.sensors.readings import Reading, WindReading, wind_cell

__all__ = ["READING_COLUMNS", "RunDirectory", "decision_record"]

READING_COLUMNS = ("t_received_s", "sensor", "t", "x_m", "y_m", "value", "status", "reason")


def _r(a, nd: int = 4) -> Any:
    """Rounded plain lists (deterministic, compact JSON)."""
    return np.round(np.asarray(a, dtype=float), nd).tolist()


def decision_record(cmd: Commands, estimate: dict[str, float]) -> dict[str, Any]:
    """One tick's decisions as plain JSON data: time, estimate summary, goals, setpoints (and
    their velocities), spray rates, events and safety interventions."""
    rec: dict[str, Any] = {
        "t": round(float(cmd.t_s), 6),
        "estimate": {k: round(float(v), 6) for k, v in estimate.items()},
        "goals_m": _r(cmd.goals_m, 3),
        "setpoints_m": _r(cmd.setpoints_m, 3),
        "velocities_m_s": _r(cmd.setpoint_velocities_m_s, 3),
        "rates": _r(cmd.rates, 6),
        "guided": [bool(b) for b in cmd.guided],
        "in_coverage": [bool(b) for b in cmd.in_coverage],
    }
    if cmd.wind is not None:
        rec["wind"] = dict(cmd.wind)
    if cmd.goal_update is not None:
        rec["goal_update"] = True
    if cmd.events:
        rec["events"] = [{"vehicle": e.vehicle, "kind": e.kind.value, "reason": e.reason} for e in cmd.events]
    if cmd.interventions:
        rec["interventions"] = [
            {"rule": iv.rule, "vehicle": iv.vehicle, "detail": iv.detail} for iv in cmd.interventions
        ]
    return rec


def _cell(v: object) -> object:
    """A CSV cell: floats by repr (inf and nan spelled out), anything else as it is."""
    if isinstance(v, float):
        return repr(v) if math.isfinite(v) else str(v)
    return v


class RunDirectory:
    """Opens the run directory's streams; every write is flushed at once."""

    def __init__(self, out: Path) -> None:
        self.out = Path(out)
        self.out.mkdir(parents=True, exist_ok=True)
        self._readings_fh = open(self.out / "readings.csv", "w", newline="")  # noqa: SIM115
        self._readings = csv.writer(self._readings_fh)
        self._readings.writerow(READING_COLUMNS)
        self._readings_fh.flush()
        self._decisions = open(self.out / "decisions.jsonl", "w")  # noqa: SIM115
        self.counts = {"readings": 0, "decisions": 0}

    def tlog_pattern(self) -> Path:
        """Where each vehicle's .tlog goes, ``{sysid}`` replaced by the link."""
        return self.out / "vehicle-{sysid}.tlog"

    def reading(self, t_received_s: float, r: object, status: str, reason: str = "") -> None:
        """One row of readings.csv: the item, its verdict and why."""
        if type(r) is Reading and type(r.sensor) is int and not reason and status.isidentifier():
            # the common row, as the csv writer spells it: every cell plain (no quoting needed;
            # a Reading's numbers are finite) and the writer's "\r\n"
            self._readings_fh.write(
                f"{round(t_received_s, 6)!r},{r.sensor},{r.t!r},{r.x_m!r},{r.y_m!r},{r.value!r},{status},\r\n"
            )
            self.counts["readings"] += 1
            return
        vals = [getattr(r, k, "") for k in ("sensor", "t", "x_m", "y_m", "value")]
        if isinstance(r, WindReading):  # a weather station's: its value cell holds the wind
            vals[4] = wind_cell(r.wind_m_s, r.wind_from_deg)
        self._readings.writerow([repr(round(t_received_s, 6)), *map(_cell, vals), status, reason])
        self.counts["readings"] += 1

    def flush_readings(self) -> None:
        """Flush readings.csv (after each validated batch)."""
        if not self._readings_fh.closed:
            self._readings_fh.flush()

    def decision(self, record: dict[str, Any]) -> None:
        """One line of decisions.jsonl (flushed)."""
        self._decisions.write(json.dumps(record, separators=(",", ":"), allow_nan=False) + "\n")
        self._decisions.flush()
        self.counts["decisions"] += 1

    def summary(self, data: dict[str, Any]) -> Path:
        """summary.json, written whole (through a partial file, then renamed)."""
        p = self.out / "summary.json"
        tmp = p.with_suffix(".json.partial")
        tmp.write_text(json.dumps(data, indent=1) + "\n", encoding="utf-8")
        tmp.replace(p)
        return p

    def close(self) -> None:
        """Flush and close the streams."""
        for fh in (self._readings_fh, self._decisions):
            if not fh.closed:
                fh.flush()
                fh.close()
