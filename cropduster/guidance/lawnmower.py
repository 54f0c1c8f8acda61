"""The lawnmower baseline, in one place: boustrophedon lanes, the planned pass (routes and one
uniform rate per vehicle), its spray law, and the equal-pesticide comparison mission.

`control.law = "lawnmower"` (params: `total`, what each vehicle's pass releases; None: a tank)
registers `Lawnmower` as a spray-law name; `cropduster.control.make_plan` turns it into a
`LanePass` by `plan_pass`, whose `law` sprays the planned rate while a vehicle's reference is on
a lane and nothing on transits and connections. Lanes are in the caller's length unit; the pass
works in metres and seconds, its rates in model units (amount per model time unit).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import shapely
from shapely.geometry import LineString, Polygon

from cropduster.config import Mission, mission_from_dict
from cropduster.config.product import model_units_tree
from cropduster.errors import ConfigError
from cropduster.guidance.laws import SprayContext, register_spray_law
from cropduster.guidance.routes import Route, route_inside
from cropduster.validate import nonneg

__all__ = [
    "boustrophedon",
    "lawnmower_paths",
    "swath_coverage",
    "Lawnmower",
    "LaneLaw",
    "LanePass",
    "plan_pass",
    "uniform_rates",
    "equal_pesticide",
]


# --------------------------------------------------------------------------------------- lanes
def boustrophedon(polygon: Polygon, swath: float, *, start_low: bool = True) -> np.ndarray:
    """Waypoints of a lawnmower sweep: lanes along x spaced `swath` in y, alternating direction.

    Lane j sits at y = ymin + swath/2 + j·swath (the last lane is pulled in to ymax − swath/2 so
    the top strip is covered); each lane runs across every piece of polygon it meets.
    """
    if not swath > 0:
        raise ConfigError("swath", swath, "must be > 0")
    xmin, ymin, xmax, ymax = polygon.bounds
    height = ymax - ymin
    nl = max(1, math.ceil(height / swath - 1e-9))
    ys = ymin + swath / 2 + swath * np.arange(nl)
    ys[-1] = min(ys[-1], ymax - swath / 2) if nl > 1 else ymin + height / 2
    if not start_low:
        ys = ys[::-1]
    pts: list[tuple[float, float]] = []
    forward = True
    for y in ys:
        line = LineString([(xmin - 1.0, y), (xmax + 1.0, y)])
        inter = polygon.intersection(line)
        segs = [g for g in getattr(inter, "geoms", [inter]) if isinstance(g, LineString)]
        segs = [s for s in segs if not s.is_empty and s.length > 0]
        if not segs:
            continue
        xs = sorted(
            (min(s.coords[0][0], s.coords[-1][0]), max(s.coords[0][0], s.coords[-1][0])) for s in segs
        )
        if not forward:
            xs = [(b, a) for a, b in reversed(xs)]
        for a, b in xs:
            pts.append((a, y))
            pts.append((b, y))
        forward = not forward
    return np.array(pts, dtype=float)


def lawnmower_paths(polygon: Polygon, swath: float, count: int) -> list[np.ndarray]:
    """Split the field into `count` horizontal bands of whole lanes, one boustrophedon each."""
    if count < 1:
        raise ConfigError("count", count, "must be >= 1")
    xmin, ymin, xmax, ymax = polygon.bounds
    nl = max(1, math.ceil((ymax - ymin) / swath - 1e-9))
    bounds = np.linspace(0, nl, count + 1).round().astype(int)
    paths = []
    for i in range(count):
        lo = ymin + bounds[i] * swath
        hi = min(ymax, ymin + bounds[i + 1] * swath)
        if hi <= lo:
            paths.append(np.empty((0, 2)))
            continue
        band = polygon.intersection(shapely.box(xmin - 1, lo, xmax + 1, hi))
        if band.is_empty:
            paths.append(np.empty((0, 2)))
            continue
        paths.append(boustrophedon(band, swath, start_low=(i % 2 == 0)))
    return paths


def swath_coverage(polygon: Polygon, paths: Sequence[np.ndarray], swath: float) -> float:
    """Fraction of the polygon's area within swath/2 of any path (flat ends)."""
    lines = [LineString(p) for p in paths if len(p) >= 2]
    if not lines:
        return 0.0
    cover = shapely.union_all([ln.buffer(swath / 2, cap_style="flat") for ln in lines])
    return float(cover.intersection(polygon).area / polygon.area)


# ----------------------------------------------------------------------------- the spray law
@register_spray_law("lawnmower")
@dataclass(frozen=True)
class Lawnmower:
    """The request `control.law = "lawnmower"` makes: each vehicle's pass releases `total`
    (None: its payload). Not a law by itself: `plan_pass` turns it into routes and a LaneLaw."""

    total: float | None = None

    def __post_init__(self) -> None:
        if self.total is not None:
            object.__setattr__(self, "total", nonneg("total", self.total))


@dataclass(frozen=True)
class LaneLaw:
    """Uniform spraying on the lanes: vehicle i sprays `rates[i]` (model units) while the
    reference of `routes[i]` is on a lane, 0 in transit, on connections and after its pass.
    The routes start at model time `start` and run in seconds (`time_scale_s` per model unit)."""

    routes: tuple[Route | None, ...]
    rates: np.ndarray
    start: float
    time_scale_s: float

    def __call__(self, ctx: SprayContext) -> np.ndarray:
        tau = (ctx.t - self.start) * self.time_scale_s
        return np.array(
            [self.rates[i] if r is not None and r.spraying(tau) else 0.0 for i, r in enumerate(self.routes)]
        )


# ----------------------------------------------------------------------------------- the pass
@dataclass(frozen=True)
class LanePass:
    """A planned lawnmower pass: each vehicle's route (None: no lanes for it) and the law."""

    routes: tuple[Route | None, ...]
    law: LaneLaw

    @property
    def rates(self) -> np.ndarray:
        """Each vehicle's uniform rate on its lanes (model units)."""
        return self.law.rates


def plan_pass(mission: Mission, total: float | None = None, *, limits: bool = True) -> LanePass:
    """Each vehicle: transit (spray off, max speed) to its lanes, then one pass over them at a
    constant speed chosen so the pass ends at t_end, spraying `total` (None: the payload) / lane
    time (uniform); connections between lanes are routed inside the field at max speed, spray
    off. A pass that cannot fit, or (with `limits`) a total above the payload or a rate above the
    pump's cap, is a ConfigError (never silently clipped)."""
    fm, veh, ctl = mission.field, mission.vehicles, mission.control
    total = float(veh.payload) if total is None else float(total)
    ts = float(fm.time_scale_s)
    vmax = float(veh.max_speed_m_s)
    if not math.isfinite(vmax):
        raise ConfigError("vehicles.max_speed_m_s", vmax, "must be finite to fly the lawnmower")
    horizon_s = float(mission.run.t_end_s) - float(ctl.start_s)
    cap = float(veh.spray_max_rate) if limits else math.inf
    if limits and total > float(veh.payload):
        raise ConfigError(
            "control.params.total", total, f"more than a tank holds (vehicles.payload = {veh.payload})"
        )
    lanes_all = lawnmower_paths(fm.polygon, float(ctl.swath_m), int(veh.count))
    routes: list[Route | None] = []
    rates = np.zeros(int(veh.count))
    for i, lanes in enumerate(lanes_all):
        if len(lanes) == 0:
            routes.append(None)
            continue
        unit = route_inside(fm.polygon, lanes, 1.0, start=veh.initial_m[i], spray_speed=1.0, lanes=True)
        seg = np.linalg.norm(np.diff(unit.points, axis=0), axis=1)
        lane_len = float(np.sum(seg[unit.spray]))
        left = horizon_s - float(np.sum(seg[~unit.spray])) / vmax
        if left <= 0 or lane_len / vmax > left * (1 + 1e-9):
            need = float(np.sum(seg)) / vmax
            raise ConfigError(
                "run.t_end_s",
                mission.run.t_end_s,
                f"vehicle {i}'s lawnmower pass needs {need:.4g} s at "
                f"vehicles.max_speed_m_s = {vmax:g} after control.start_s, "
                f"only {horizon_s:.4g} s are left",
            )
        rate = total / (left / ts)
        if rate > cap * (1 + 1e-12):
            raise ConfigError(
                "control.params.total",
                total,
                f"releasing it evenly over vehicle {i}'s lanes ({left:.4g} s) "
                f"needs rate {rate:.4g} > vehicles.spray_max_rate = {cap:g}; "
                "lower the total or raise the cap",
            )
        routes.append(
            route_inside(
                fm.polygon,
                lanes,
                vmax,
                start=veh.initial_m[i],
                spray_speed=lane_len / left if lane_len > 0 else vmax,
                lanes=True,
            )
        )
        rates[i] = rate
    rates.flags.writeable = False
    law = LaneLaw(tuple(routes), rates, float(ctl.start_s) / ts, ts)
    return LanePass(tuple(routes), law)


def uniform_rates(mission: Mission, total: float) -> np.ndarray:
    """The uniform rate (model units) each vehicle's pass needs to release `total` per vehicle
    by t_end, ignoring the payload and the pump cap (to size a fair comparison run)."""
    return plan_pass(mission, total, limits=False).rates


# ----------------------------------------------------------------------------- the comparison
def equal_pesticide(
    mission: Mission, per_vehicle_total: float, *, also: Mapping[str, Mapping[str, Any]] | None = None
) -> Mission:
    """`mission` as the lawnmower baseline releasing `per_vehicle_total` per vehicle (e.g. a CVT
    run's mean `sprayed`). If that uniform rate is above the pump cap (the lawnmower sprays only
    on its lanes, not in transit), the cap is raised to exactly the rate needed, so the
    comparison stays at equal pesticide. `also` sets further values in the same rebuild
    ({table: {key: value}}, e.g. the sorties' payload and tank). The values go into the
    mission's tree as numbers, and the tree is validated like any mission."""
    total = float(per_vehicle_total)
    tree = model_units_tree(mission)  # a job in litres rebuilt in model units (config/product.py)
    for table, values in (also or {}).items():
        tree.setdefault(table, {}).update(values)
    tree.setdefault("control", {}).update(law="lawnmower", params={"total": total})
    need = float(uniform_rates(mission, total).max())
    if need > float(mission.vehicles.spray_max_rate):
        tree.setdefault("vehicles", {})["spray_max_rate"] = need
    base = mission.path.parent if mission.path is not None else "."
    return mission_from_dict(tree, base=base, path=mission.path)
