"""Drone guidance: virtual 1st/2nd-order dynamics, prescribed paths and pluggable spray laws.

Nothing here knows about the field model, sockets or wall time: positions are arrays in one
consistent length unit, times in one time unit (the caller picks; `simulate` uses metres and
seconds for motion and model units for spraying).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from functools import lru_cache
from typing import Any

import numpy as np
import scipy.linalg
import scipy.sparse
import scipy.sparse.csgraph
import shapely
from shapely.geometry import LineString, Polygon

from cropduster.errors import ConfigError
from cropduster.validate import nonneg, positive

__all__ = [
    "check_gains",
    "Dynamics",
    "VehicleState",
    "WaypointPath",
    "Route",
    "inside_path",
    "route_inside",
    "SprayContext",
    "SprayLaw",
    "SPRAY_LAWS",
    "register_spray_law",
    "make_spray_law",
    "limit_rates",
    "OriginalLaw",
    "ProportionalLaw",
]


def check_gains(order: Any, kp: Any, kv: Any, *, prefix: str = "") -> tuple[int, float, float]:
    """The dynamics' own parameters, checked here once (Dynamics and a mission's [vehicles] both
    call this): order 1 or 2, kp > 0, kv >= 0, finite. Errors name `prefix` + the parameter
    ("kp", or "vehicles.kp" from a mission)."""
    if isinstance(order, bool) or order not in (1, 2):
        raise ConfigError(f"{prefix}order", order, "must be 1 or 2")
    return int(order), positive(f"{prefix}kp", kp), nonneg(f"{prefix}kv", kv)


# --------------------------------------------------------------------------------------------
# Motion
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class VehicleState:
    """Positions (n, 2) and velocities (n, 2) of a team, in the caller's units."""

    position: np.ndarray
    velocity: np.ndarray

    @classmethod
    def at_rest(cls, position: np.ndarray) -> VehicleState:
        p = np.array(position, dtype=float).reshape(-1, 2)
        return cls(p, np.zeros_like(p))


@lru_cache(maxsize=64)
def _propagator(kp: float, kv: float, dt: float) -> np.ndarray:
    """exp(A dt) for x'' = -kp x - kv x', state (x, v): exact for any kp, kv >= 0."""
    a = np.array([[0.0, 1.0], [-kp, -kv]])
    return scipy.linalg.expm(a * dt)


def _clip_norm(v: np.ndarray, limit: float) -> tuple[np.ndarray, np.ndarray]:
    """Scale rows of v whose Euclidean norm exceeds limit down to it; also return which did."""
    n = np.linalg.norm(v, axis=-1)
    over = n > limit
    if np.any(over):
        v = v.copy()
        v[over] *= (limit / n[over])[:, None]
    return v, over


@dataclass(frozen=True)
class Dynamics:
    """Virtual vehicle dynamics toward a goal p̄ (the paper's eq. for actuator motion).

    order 1: ṗ = −kp (p − p̄)           (kv unused);
    order 2: p̈ = −kp (p − p̄) − kv ṗ.
    Each step first takes the *exact* solution of the linear ODE with the goal held constant
    over the step (matrix exponential), so with no limit active it matches the analytic
    solution to rounding. If that step would exceed max_accel (mean acceleration over the step)
    or max_speed, those vehicles instead take a semi-implicit Euler step whose acceleration
    and then velocity are clipped to the limits, so the limits always hold exactly.
    """

    order: int = 2
    kp: float = 6.0
    kv: float = 1.0
    max_speed: float = math.inf
    max_accel: float = math.inf

    def __post_init__(self) -> None:
        check_gains(self.order, self.kp, self.kv)
        for name in ("max_speed", "max_accel"):
            positive(name, getattr(self, name), allow_inf=True)

    def step(self, state: VehicleState, goal: np.ndarray, dt: float) -> VehicleState:
        """Advance every vehicle by dt toward its goal (rows of goal, same shape as position)."""
        if not dt > 0:
            raise ConfigError("dt", dt, "must be > 0")
        p = state.position
        v = state.velocity
        g = np.broadcast_to(np.asarray(goal, dtype=float), p.shape)
        if self.order == 1:
            decay = math.exp(-self.kp * dt)
            p_new = g + (p - g) * decay
            v_new = (p_new - p) / dt
            v_new, over = _clip_norm(v_new, self.max_speed)
            if np.any(over):
                p_new = p_new.copy()
                p_new[over] = p[over] + v_new[over] * dt
            return VehicleState(p_new, v_new)
        m = _propagator(float(self.kp), float(self.kv), float(dt))
        x = p - g
        x_new = m[0, 0] * x + m[0, 1] * v
        v_new = m[1, 0] * x + m[1, 1] * v
        acc = np.linalg.norm(v_new - v, axis=-1) / dt
        spd = np.linalg.norm(v_new, axis=-1)
        bad = (acc > self.max_accel) | (spd > self.max_speed)
        p_new = g + x_new
        if np.any(bad):
            p_new = p_new.copy()
            v_new = v_new.copy()
            a = -self.kp * (p[bad] - g[bad]) - self.kv * v[bad]
            a, _ = _clip_norm(a, self.max_accel)
            vb = v[bad] + a * dt
            # Projection onto the speed ball is non-expansive, so |Δv| stays <= max_accel·dt
            # whenever the previous speed was within the limit.
            vb, _ = _clip_norm(vb, self.max_speed)
            v_new[bad] = vb
            p_new[bad] = p[bad] + vb * dt
        return VehicleState(p_new, v_new)


@dataclass(frozen=True)
class WaypointPath:
    """A polyline flown at constant speed: position(t) for open-loop (prescribed) motion."""

    points: np.ndarray
    speed: float

    def __post_init__(self) -> None:
        pts = np.asarray(self.points, dtype=float)
        if pts.ndim != 2 or pts.shape[1] != 2 or len(pts) < 1:
            raise ConfigError("points.shape", pts.shape, "need (k>=1, 2)")
        if not (self.speed > 0 and math.isfinite(self.speed)):
            raise ConfigError("speed", self.speed, "must be finite and > 0")
        object.__setattr__(self, "points", pts)

    @property
    def cumulative(self) -> np.ndarray:
        seg = np.linalg.norm(np.diff(self.points, axis=0), axis=1)
        return np.concatenate([[0.0], np.cumsum(seg)])

    @property
    def length(self) -> float:
        return float(self.cumulative[-1])

    @property
    def duration(self) -> float:
        return self.length / self.speed

    def position(self, t: float) -> np.ndarray:
        """Point reached after flying for t (clamped to the ends)."""
        s = np.clip(t * self.speed, 0.0, self.length)
        c = self.cumulative
        if len(self.points) == 1 or self.length == 0.0:
            return self.points[0].copy()
        i = int(np.clip(np.searchsorted(c, s, side="right") - 1, 0, len(c) - 2))
        seglen = c[i + 1] - c[i]
        f = 0.0 if seglen == 0 else (s - c[i]) / seglen
        return self.points[i] + f * (self.points[i + 1] - self.points[i])

    def linestring(self) -> LineString:
        pts = self.points if len(self.points) > 1 else np.vstack([self.points, self.points])
        return LineString(pts)


@dataclass(frozen=True)
class Route:
    """A polyline with a speed and a spray flag per segment: the reference point of a prescribed
    (open-loop) flight. `position(t)` is where the reference is after t; `spraying(t)` whether
    the segment it is on is a spray lane (lawnmower) or a transit/connection leg."""

    points: np.ndarray
    speeds: np.ndarray
    spray: np.ndarray

    def __post_init__(self) -> None:
        pts = np.asarray(self.points, dtype=float).reshape(-1, 2)
        if len(pts) < 1:
            raise ConfigError("points", pts.shape, "need at least one waypoint")
        k = max(len(pts) - 1, 0)
        sp = np.broadcast_to(np.asarray(self.speeds, dtype=float), (k,)).copy()
        if np.any(~np.isfinite(sp)) or np.any(sp <= 0):
            raise ConfigError("speeds", sp.tolist(), "must be finite and > 0")
        fl = np.broadcast_to(np.asarray(self.spray, dtype=bool), (k,)).copy()
        seg = np.linalg.norm(np.diff(pts, axis=0), axis=1)
        times = np.concatenate([[0.0], np.cumsum(seg / sp)]) if k else np.zeros(1)
        for name, v in (("points", pts), ("speeds", sp), ("spray", fl), ("_times", times),
                        ("_lengths", seg)):
            v.flags.writeable = False
            object.__setattr__(self, name, v)

    @property
    def duration(self) -> float:
        return float(self._times[-1])

    @property
    def spray_time(self) -> float:
        """Time spent on spray segments."""
        return float(np.sum(np.diff(self._times)[self.spray])) if len(self.spray) else 0.0

    def _segment(self, t: float) -> int:
        return int(np.clip(np.searchsorted(self._times, t, side="right") - 1, 0,
                           max(len(self._times) - 2, 0)))

    def position(self, t: float) -> np.ndarray:
        """Reference point after flying for t (held at the ends)."""
        if len(self.points) == 1:
            return self.points[0].copy()
        t = float(np.clip(t, 0.0, self.duration))
        i = self._segment(t)
        span = self._times[i + 1] - self._times[i]
        f = 0.0 if span == 0 else (t - self._times[i]) / span
        return self.points[i] + f * (self.points[i + 1] - self.points[i])

    def spraying(self, t: float) -> bool:
        """Is the reference on a spray segment at t (0 <= t < duration)?"""
        if len(self.spray) == 0 or not (0.0 <= t < self.duration):
            return False
        return bool(self.spray[self._segment(t)])


def _polygon_vertices(polygon: Polygon) -> np.ndarray:
    rings = [polygon.exterior, *polygon.interiors]
    return np.vstack([np.asarray(r.coords)[:-1] for r in rings])


def _covered(region, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Which straight segments a[j] -> b[j] lie inside `region` (a slightly grown polygon)."""
    lines = shapely.linestrings(np.stack([a, b], axis=1))
    same = np.all(np.isclose(a, b), axis=1)
    ok = shapely.covers(region, lines)
    ok[same] = shapely.covers(region, shapely.points(a[same]))
    return ok


def inside_path(polygon: Polygon, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Shortest path from a to b that stays inside the polygon (both ends inside): the straight
    segment when it is inside, else Dijkstra on the visibility graph of a, b and the polygon's
    vertices (a shortest path inside a polygon bends only at its vertices). Returns (k>=2, 2)."""
    a = np.asarray(a, dtype=float).reshape(2)
    b = np.asarray(b, dtype=float).reshape(2)
    xmin, ymin, xmax, ymax = polygon.bounds
    grown = polygon.buffer(1e-9 * max(xmax - xmin, ymax - ymin, 1e-300))
    shapely.prepare(grown)
    if _covered(grown, a[None], b[None])[0]:
        return np.vstack([a, b])
    nodes = np.vstack([a, b, _polygon_vertices(polygon)])
    n = len(nodes)
    i, j = np.triu_indices(n, 1)
    vis = _covered(grown, nodes[i], nodes[j])
    w = np.linalg.norm(nodes[i] - nodes[j], axis=1)
    graph = scipy.sparse.coo_matrix((w[vis], (i[vis], j[vis])), shape=(n, n)).tocsr()
    dist, pred = scipy.sparse.csgraph.dijkstra(graph, directed=False, indices=0,
                                                return_predecessors=True)
    if not np.isfinite(dist[1]):
        raise ConfigError("path", [a.tolist(), b.tolist()], "no path inside the polygon")
    order = [1]
    while order[-1] != 0:
        order.append(int(pred[order[-1]]))
    return nodes[order[::-1]]


def route_inside(polygon: Polygon, waypoints: np.ndarray, speed: float, *,
                 start: np.ndarray | None = None, spray_speed: float | None = None,
                 lanes: bool = False) -> Route:
    """A Route from `start` (if given) through `waypoints` whose every leg stays inside the
    polygon (legs that would leave it are replaced by `inside_path`). With `lanes=True` the
    waypoints are lane pairs (w0-w1, w2-w3, ...): lane legs fly at `spray_speed` with spray on;
    the transit from `start` and every connection between lanes fly at `speed`, spray off."""
    pts = np.asarray(waypoints, dtype=float).reshape(-1, 2)
    if start is not None:
        pts = np.vstack([np.asarray(start, dtype=float).reshape(1, 2), pts])
    first_lane = 2 if start is not None else 1  # leg k runs pts[k-1] -> pts[k]
    out = [pts[:1]]
    speeds: list[float] = []
    flags: list[bool] = []
    for k in range(1, len(pts)):
        lane = lanes and k >= first_lane and (k - first_lane) % 2 == 0
        leg = np.vstack([pts[k - 1], pts[k]]) if lane else inside_path(polygon, pts[k - 1], pts[k])
        out.append(leg[1:])
        v = spray_speed if lane and spray_speed is not None else speed
        speeds += [v] * (len(leg) - 1)
        flags += [lane] * (len(leg) - 1)
    return Route(np.vstack(out), np.array(speeds, dtype=float), np.array(flags, dtype=bool))


# --------------------------------------------------------------------------------------------
# Spray laws
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class SprayContext:
    """What a spray law may look at: sensor readings only, never the truth field.

    Positions are model units (the field's), rates are amount per model time unit.
    `assignment[q]` is the index of the vehicle whose Voronoi cell holds sensor q.
    """

    t: float
    dt: float
    positions: np.ndarray
    sensor_positions: np.ndarray
    readings: np.ndarray
    assignment: np.ndarray
    payload_left: np.ndarray
    max_rate: float
    footprint_radius: float


SprayLaw = Callable[[SprayContext], np.ndarray]
SPRAY_LAWS: dict[str, Callable[..., SprayLaw]] = {}


def register_spray_law(name: str) -> Callable[[Callable[..., SprayLaw]], Callable[..., SprayLaw]]:
    """Decorator: register a factory `f(**params) -> SprayLaw` under `name`."""

    def deco(factory: Callable[..., SprayLaw]) -> Callable[..., SprayLaw]:
        SPRAY_LAWS[name] = factory
        return factory

    return deco


def make_spray_law(law: str | SprayLaw, params: Mapping[str, Any] | None = None, *,
                   key: str = "law", params_key: str = "") -> SprayLaw:
    """A law by registered name with parameters, or any callable passed through unchanged.

    Raises ConfigError before anything runs, naming `key` for an unknown law and
    `params_key`.name for an unknown, mistyped or out-of-range parameter (a mission passes
    key="control.law", params_key="control.params"; the law's own check names the parameter)."""
    params = dict(params or {})
    where = f"{params_key}." if params_key else ""
    if callable(law):
        if params:
            first = sorted(params)[0]
            raise ConfigError(f"{where}{first}", params[first], "parameters only apply to a named law")
        return law
    if law not in SPRAY_LAWS:
        raise ConfigError(key, law, f"unknown spray law; known: {sorted(SPRAY_LAWS)}")
    factory = SPRAY_LAWS[law]
    if dataclasses.is_dataclass(factory):
        known = [f.name for f in dataclasses.fields(factory) if f.init]
        for name in params:
            if name not in known:
                raise ConfigError(f"{where}{name}", params[name],
                                  f"not a parameter of law {law!r}; known: {known}")
    try:
        return factory(**params)
    except TypeError as exc:
        name = sorted(params)[0] if params else "params"
        raise ConfigError(f"{where}{name}", params.get(name),
                          f"bad parameters for law {law!r}: {exc}") from None
    except ConfigError as exc:  # the law checked one of its parameters: place it under params_key
        if not where:
            raise
        raise ConfigError(f"{where}{exc.key}", exc.value, exc.reason) from None


def limit_rates(rates: np.ndarray, ctx: SprayContext) -> np.ndarray:
    """Clip law output to [0, max_rate] and to what the tank holds for this step (the tank is
    charged rate x dt, so a vehicle never releases more than its payload)."""
    r = np.nan_to_num(np.asarray(rates, dtype=float).reshape(-1), nan=0.0, posinf=ctx.max_rate)
    r = np.clip(r, 0.0, ctx.max_rate)
    left = np.maximum(ctx.payload_left, 0.0)
    r = np.minimum(r, left / ctx.dt)
    r[left <= 0] = 0.0
    return r


def _cell_means(ctx: SprayContext) -> np.ndarray:
    n = len(ctx.positions)
    sums = np.bincount(ctx.assignment, weights=ctx.readings, minlength=n)[:n]
    counts = np.bincount(ctx.assignment, minlength=n)[:n]
    return np.divide(sums, counts, out=np.zeros(n), where=counts > 0)


@dataclass(frozen=True)
class OriginalLaw:
    """FO-Diff-MAS2D's law: rate_i = k·(payload left)·(mean reading in vehicle i's cell)."""

    k: float = 1.0

    def __post_init__(self) -> None:
        object.__setattr__(self, "k", nonneg("k", self.k))

    def __call__(self, ctx: SprayContext) -> np.ndarray:
        return self.k * np.maximum(ctx.payload_left, 0.0) * np.maximum(_cell_means(ctx), 0.0)


@dataclass(frozen=True)
class ProportionalLaw:
    """rate_i = k·(estimated pest amount under the footprint) = k·(mean reading within the
    footprint, or the nearest sensor's if none is inside)·(footprint area)."""

    k: float = 1.0

    def __post_init__(self) -> None:
        object.__setattr__(self, "k", nonneg("k", self.k))

    def __call__(self, ctx: SprayContext) -> np.ndarray:
        d = np.linalg.norm(ctx.positions[:, None, :] - ctx.sensor_positions[None, :, :], axis=2)
        inside = d <= ctx.footprint_radius
        counts = inside.sum(axis=1)
        sums = (inside * ctx.readings[None, :]).sum(axis=1)
        nearest = ctx.readings[np.argmin(d, axis=1)]
        mean = np.where(counts > 0, sums / np.maximum(counts, 1), nearest)
        area = math.pi * ctx.footprint_radius**2
        return self.k * np.maximum(mean, 0.0) * area


register_spray_law("original")(OriginalLaw)
register_spray_law("proportional")(ProportionalLaw)

