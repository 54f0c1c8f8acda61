"""`cropduster plan --from-readings`: the forecast from a survey of readings instead of the
mission's sources.

The survey (CSV with a header `sensor,t,x_m,y_m,value`: sensor id, time in seconds on the
mission clock, position in local metres, reading in model density units) is assimilated by
`cropduster.estimator.filter.Estimator` in time order. The closed loop
(`cropduster.simulation.closed_loop`) takes a mission's point sources, not a density field, so
the estimate enters it as sources: the estimator's source-rate field at the end of the survey,
summed over blocks of `block` x `block` grid nodes (trapezoid weights), each block holding at
least `keep` of the total becoming a constant-rate point source at its rate-weighted centre.
The infestation is then forecast from t = 0 with those sources (the survey's own t = 0).
Limits: a source whose rate changes in time is forecast at its rate at the end of the survey."""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np

from cropduster.config import Mission, mission_from_dict
from cropduster.errors import ConfigError
from cropduster.sensors import Reading, ReadingError

__all__ = ["COLUMNS", "read_readings", "surveyed_mission"]

COLUMNS = ("sensor", "t", "x_m", "y_m", "value")


def read_readings(path: Path) -> list[Reading]:
    """The survey CSV -> readings; ConfigError naming the file, the row and the value."""
    key = "--from-readings"
    try:
        with open(path, newline="", encoding="utf-8") as fh:
            rows = list(csv.DictReader(fh))
    except OSError as exc:
        raise ConfigError(key, str(path), f"cannot read: {exc.strerror}") from None
    if not rows or any(c not in rows[0] for c in COLUMNS):
        raise ConfigError(key, str(path), f"needs a header with columns {','.join(COLUMNS)}")
    out = []
    for n, row in enumerate(rows, start=2):
        try:
            sid = row["sensor"]
            sensor: int | str = int(sid) if sid.strip().isdigit() else sid
            vals = [float(row[c]) for c in COLUMNS[1:]]
            out.append(Reading(sensor, *vals))
        except (ValueError, TypeError, ReadingError) as exc:
            raise ConfigError(key, str(path), f"line {n}: {dict(row)}: {exc}") from None
    return out


def _node_weights(n: int, h: float) -> np.ndarray:
    """Trapezoid weights of n + 1 nodes spaced h."""
    w = np.full(n + 1, h)
    w[[0, -1]] = h / 2
    return w


def surveyed_mission(
    mission: Mission, readings: list[Reading], *, block: int = 4, keep: float = 0.01
) -> tuple[Mission, dict]:
    """`mission` with its sources replaced by those the survey implies, and a report of the
    estimate (sources, estimated amount at the survey's end, readings accepted/rejected)."""
    from cropduster.estimator.filter import Estimator

    if not readings:
        raise ConfigError("--from-readings", 0, "the survey has no readings")
    est = Estimator(mission)
    times = sorted({r.t for r in readings})
    by_t: dict[float, list[Reading]] = {}
    for r in readings:
        by_t.setdefault(r.t, []).append(r)
    for t in times:
        est.update(t, by_t[t])
    s = np.maximum(np.asarray(est.source_rate, dtype=float), 0.0)  # (ny+1, nx+1)
    ny, nx = s.shape[0] - 1, s.shape[1] - 1
    f = mission.field
    hx, hy = f.width / nx, f.height / ny
    amount = s * _node_weights(ny, hy)[:, None] * _node_weights(nx, hx)[None, :]
    total = float(amount.sum())
    if total <= 0:
        raise ConfigError("--from-readings", len(readings), "the survey shows no pest source")
    xs, ys = np.meshgrid(np.linspace(0, f.width, nx + 1), np.linspace(0, f.height, ny + 1))
    sources = []
    for j in range(0, ny + 1, block):
        for i in range(0, nx + 1, block):
            a = amount[j : j + block, i : i + block]
            q = float(a.sum())
            if q < keep * total:
                continue
            cx = float((a * xs[j : j + block, i : i + block]).sum() / q)
            cy = float((a * ys[j : j + block, i : i + block]).sum() / q)
            x_m, y_m = (float(v) for v in f.to_metres([cx, cy]))
            sources.append({"position_m": [x_m, y_m], "rate": q})
    raw = dict(mission.raw)
    raw["sources"] = sources
    base = mission.path.parent if mission.path is not None else "."
    derived = mission_from_dict(raw, base=base, path=mission.path)
    report = {
        "readings": len(readings),
        "survey_end_s": times[-1],
        "estimated_amount": float(est.amount()),
        "sources": sources,
        "source_rate_total": total,
    }
    return derived, report
