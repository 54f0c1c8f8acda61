"""Prescribed (open-loop) motion: a polyline flown at constant speed, a route with a speed and
a spray flag per segment, and the shortest path that stays inside a possibly non-convex field."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import scipy.sparse
import scipy.sparse.csgraph
import shapely
from shapely.geometry import LineString, Polygon

from cropduster.errors import ConfigError

__all__ = ["WaypointPath", "Route", "inside_path", "route_inside"]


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
        """Distance flown at each waypoint (k,), from 0."""
        seg = np.linalg.norm(np.diff(self.points, axis=0), axis=1)
        return np.concatenate([[0.0], np.cumsum(seg)])

    @property
    def length(self) -> float:
        """Total length of the polyline."""
        return float(self.cumulative[-1])

    @property
    def duration(self) -> float:
        """Time to fly the whole polyline at `speed`."""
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
        """The polyline as a shapely LineString (a single point doubled)."""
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
    _times: np.ndarray = field(init=False, repr=False, compare=False)  # arrival at each point
    _lengths: np.ndarray = field(init=False, repr=False, compare=False)  # segment lengths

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
        for name, v in (("points", pts), ("speeds", sp), ("spray", fl), ("_times", times), ("_lengths", seg)):
            v.flags.writeable = False
            object.__setattr__(self, name, v)

    @property
    def duration(self) -> float:
        """Time to fly the whole route."""
        return float(self._times[-1])

    @property
    def spray_time(self) -> float:
        """Time spent on spray segments."""
        return float(np.sum(np.diff(self._times)[self.spray])) if len(self.spray) else 0.0

    def _segment(self, t: float) -> int:
        """Index of the segment the reference is on at t (the last one past the end)."""
        return int(
            np.clip(np.searchsorted(self._times, float(t), side="right") - 1, 0, max(len(self._times) - 2, 0))
        )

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
    """Every vertex of the polygon's rings (exterior and holes), closing vertices dropped."""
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
    dist, pred = scipy.sparse.csgraph.dijkstra(graph, directed=False, indices=0, return_predecessors=True)
    if not np.isfinite(dist[1]):
        raise ConfigError("path", [a.tolist(), b.tolist()], "no path inside the polygon")
    order = [1]
    while order[-1] != 0:
        order.append(int(pred[order[-1]]))
    return nodes[order[::-1]]


def route_inside(
    polygon: Polygon,
    waypoints: np.ndarray,
    speed: float,
    *,
    start: np.ndarray | None = None,
    spray_speed: float | None = None,
    lanes: bool = False,
) -> Route:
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
