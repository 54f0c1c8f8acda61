"""The live map's state: what the page draws, as dataclasses that become plain JSON.

Everything is in the field's local metres (x east, y north, cropduster.geo) and mission seconds.
A ``FieldView`` is sent once to each browser; a ``MapState`` at most ~5 times a second; the grids
(``HeatLayers``: estimate, truth, as-applied coverage) about once a second, as they are the
heaviest part. The fields follow what the run directory records (cropduster.service.rundir):
goals, interventions and rates from decisions.jsonl, readings from readings.csv, the drones from
the vehicles' telemetry.
"""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from shapely.geometry import MultiPoint, Point
from shapely.ops import voronoi_diagram

from cropduster.web.tiles import Basemap

__all__ = [
    "FieldView",
    "Grid",
    "DroneView",
    "ReadingView",
    "InterventionView",
    "QueueEntry",
    "RefillView",
    "MapState",
    "HeatLayers",
    "field_view",
    "voronoi_polygons",
    "fields_of",
    "to_json",
    "SCHEMA_VERSION",
]

SCHEMA_VERSION = 1


def _ring(poly: Any) -> list[list[float]]:
    """A shapely polygon's exterior as [[x, y], ...] rounded to the centimetre."""
    return [[round(float(x), 2), round(float(y), 2)] for x, y in poly.exterior.coords]


@dataclass(frozen=True)
class FieldView:
    """The static picture: field outline, no-spray zones, bounds, drone count and footprint
    (and the basemap's tiles where the user gave --web-tiles)."""

    name: str
    polygon: list[list[float]]
    no_spray: list[list[list[float]]]
    bounds: tuple[float, float, float, float]  # xmin, ymin, xmax, ymax
    drones: int
    footprint_radius_m: float
    sensors: list[list[float]] = field(default_factory=list)
    basemap: Basemap | None = None  # tiles under the field (--web-tiles), cropduster.web.tiles
    schema: int = SCHEMA_VERSION


def field_view(mission: Any) -> FieldView:
    """The FieldView of a loaded cropduster.config Mission."""
    f, v = mission.field, mission.vehicles
    xmin, ymin, xmax, ymax = (float(b) for b in f.polygon.bounds)
    sensors = np.asarray(mission.sensors.positions_m, dtype=float).reshape(-1, 2)
    return FieldView(
        name=str(mission.name),
        polygon=_ring(f.polygon),
        no_spray=[_ring(p) for p in f.no_spray],
        bounds=(xmin, ymin, xmax, ymax),
        drones=int(v.count),
        footprint_radius_m=float(v.footprint_radius_m),
        sensors=np.round(sensors, 2).tolist(),
    )


@dataclass(frozen=True)
class Grid:
    """Values on a regular grid of cell centres: row j at y0 + j*dy, column i at x0 + i*dx,
    ``values`` row-major (ny rows of nx), None where there is no value (outside the field)."""

    x0: float
    y0: float
    dx: float
    dy: float
    nx: int
    ny: int
    values: list[float | None]
    vmax: float

    @classmethod
    def from_array(cls, a: np.ndarray, bounds: Sequence[float], digits: int = 3) -> Grid:
        """A Grid of the (ny, nx) array ``a`` spanning ``bounds`` (xmin, ymin, xmax, ymax) cell
        edge to cell edge; NaN becomes None."""
        a = np.asarray(a, dtype=float)
        ny, nx = a.shape
        xmin, ymin, xmax, ymax = (float(b) for b in bounds)
        dx, dy = (xmax - xmin) / nx, (ymax - ymin) / ny
        flat = np.round(a, digits).ravel()
        ok = np.isfinite(flat)
        vals: list[float | None] = [float(v) if k else None for v, k in zip(flat.tolist(), ok, strict=True)]
        vmax = float(np.max(flat[ok])) if ok.any() else 0.0
        return cls(xmin + dx / 2, ymin + dy / 2, dx, dy, nx, ny, vals, vmax)


@dataclass(frozen=True)
class HeatLayers:
    """The grids, refreshed about once a second: the planner's estimate, the world's truth where
    the run knows it (demo, replay), and the as-applied spray so far."""

    t_s: float
    estimate: Grid | None = None
    truth: Grid | None = None
    coverage: Grid | None = None
    estimate_label: str = "estimate"


@dataclass(frozen=True)
class DroneView:
    """One drone as its telemetry shows it (None: not known yet)."""

    index: int
    sysid: int | None
    x_m: float | None
    y_m: float | None
    heading_deg: float | None
    mode: str
    armed: bool
    pump: bool
    pump_fraction: float
    tank_pct: float | None
    battery_pct: float | None
    link_age_s: float | None  # mission seconds since its last message
    track: list[list[float]] = field(default_factory=list)  # recent [x, y], oldest first
    in_coverage: bool = False


@dataclass(frozen=True)
class ReadingView:
    """One reading of the current sensor period; ``reason`` says why it was rejected."""

    x_m: float
    y_m: float
    value: float
    rejected: bool = False
    reason: str = ""


@dataclass(frozen=True)
class InterventionView:
    """A safety intervention or event: when, which rule, which drone (None: the team)."""

    t_s: float
    rule: str
    vehicle: int | None
    detail: str = ""


@dataclass(frozen=True)
class QueueEntry:
    """A drone waiting for the tender: its index and the mission seconds it has waited."""

    vehicle: int
    waiting_s: float


@dataclass(frozen=True)
class RefillView:
    """The refill cycle as the crew follows it: each drone's phase (cropduster.refills.Phase
    values: flying, to_station, queued, landing, landed, taking_off, returning) and refills so
    far, the tenders' positions, who holds a tender's slot, and the queue in serving order."""

    phases: list[str]
    refills: list[int]
    stations: list[list[float]]
    serving: list[int] = field(default_factory=list)
    queue: list[QueueEntry] = field(default_factory=list)


@dataclass(frozen=True)
class MapState:
    """One moment of the run as the page shows it."""

    t_s: float
    drones: list[DroneView]
    goals: list[list[float]] = field(default_factory=list)
    cells: list[list[list[float]]] = field(default_factory=list)  # Voronoi cells, one per goal
    readings: list[ReadingView] = field(default_factory=list)
    interventions: list[InterventionView] = field(default_factory=list)  # newest first
    lag_s: float | None = None  # command lag: how late the tick ran (mission s)
    estimate: dict[str, float] = field(default_factory=dict)  # decisions.jsonl's summary
    t_end_s: float | None = None  # playback: the run's last tick
    refill: RefillView | None = None  # the refill cycle, where the run has one (fly, demo)


def voronoi_polygons(goals: np.ndarray, field_polygon: Any) -> list[list[list[float]]]:
    """The goals' Voronoi cells clipped to the field, one ring per goal in goal order (an empty
    ring for a goal whose cell is empty or that is not finite)."""
    g = np.asarray(goals, dtype=float).reshape(-1, 2)
    ok = np.isfinite(g).all(axis=1)
    out: list[list[list[float]]] = [[] for _ in range(len(g))]
    pts = [tuple(p) for p in g[ok]]
    if len(set(pts)) < 2:
        if len(pts) == 1:
            out[int(np.flatnonzero(ok)[0])] = _ring(field_polygon)
        return out
    cells = voronoi_diagram(MultiPoint(pts), envelope=field_polygon.envelope.buffer(50.0))
    idx = np.flatnonzero(ok)
    for cell in cells.geoms:
        clipped = cell.intersection(field_polygon)
        if clipped.is_empty:
            continue
        k = next((j for j, p in zip(idx, pts, strict=True) if cell.covers(Point(p))), None)
        if k is None:
            continue
        part = clipped if clipped.geom_type == "Polygon" else max(clipped.geoms, key=lambda q: q.area)
        out[int(k)] = _ring(part)
    return out


def _shallow(o: Any) -> Any:
    """json's fallback: a dataclass as its fields (json walks them itself, at C speed), numpy
    arrays and scalars as lists and numbers."""
    if hasattr(o, "__dataclass_fields__"):
        return vars(o)
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, np.generic):
        return o.item()
    raise TypeError(f"{type(o).__name__} is not JSON serialisable")


def _finite(o: Any) -> Any:
    if isinstance(o, float):
        return o if math.isfinite(o) else None
    if isinstance(o, dict):
        return {k: _finite(v) for k, v in o.items()}
    if isinstance(o, list | tuple):
        return [_finite(v) for v in o]
    return o


def fields_of(obj: Any) -> dict[str, Any]:
    """A state's top-level fields as a dict (shallow: nothing is copied)."""
    return dict(vars(obj)) if hasattr(obj, "__dataclass_fields__") else dict(obj)


def to_json(kind: str, payload: Any) -> str:
    """One WebSocket message: {"type": kind, "data": payload} (dataclasses and numpy included,
    NaN and infinities as null, so a browser's JSON.parse always accepts it). Encoded by json's
    C encoder in one pass; only a payload holding a non-finite number takes a second, slower one."""
    msg = {"type": kind, "data": payload}
    try:
        return json.dumps(msg, separators=(",", ":"), default=_shallow, allow_nan=False)
    except ValueError:
        loose = json.loads(json.dumps(msg, default=_shallow, allow_nan=True))
        return json.dumps(_finite(loose), separators=(",", ":"), allow_nan=False)
