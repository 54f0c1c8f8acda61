"""Density-weighted Centroidal Voronoi Tessellations over sensor readings (the paper's §3).

`lloyd` is the centralized discrete Lloyd iteration: every weighted point (a sensor and its
reading) goes to its nearest generator, every generator moves to the weighted centroid of its
points, until no generator moves more than `tol` times the size of the point cloud.
`distributed_update` / `distributed_lloyd` are the paper's distributed variant: each drone sees
only the sensors and drones within its radius R_i, doubling R_i until R_i > 2 d_i. The paper takes
d_i = farthest sensor of its cell (rule="paper"); with a small R_i on a sensor mesh that can stop
before the cell is complete (4 sensors seen, cell looks tiny). The default rule="exact" takes d_i
= farthest point of the drone's local continuous cell, which makes the cell provably its true
Voronoi cell, so the goal equals the centralized one. `Coverage` runs either, update after
update, carrying each drone's radius state (the controller's goals come from it).

Conventions (documented choices):
- Ties (a point equidistant from two generators) go to the lower generator index, in both the
  centralized and the distributed versions, so they agree exactly.
- Negative weights (noisy readings of a zero density) count as zero; NaN/inf weights are errors.
- A cell with zero total weight (no points, or all readings zero) keeps its generator where it is.
- With a `region`, generators are kept inside it, also when it is not convex: a centroid (or an
  initial generator) outside the region moves to the nearest point of the region (shapely
  nearest_points), nudged 1e-9 x size inward so that `region.covers(generator)` holds. This never
  increases the energy: for a cell the cost is W_i |p - c_i|^2 + const, and the nearest point of
  the region to c_i is at least as close as the old generator, which was inside.
- `energy[k]` is K = sum_i sum_{q in V_i} w_q |q - p_i|^2 of the k-th configuration (k = 0: the
  start, after projection), so len(energy) == iterations + 1; it never increases (up to the
  1e-9 inward nudge of a projected generator).
Inputs are never mutated.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
import shapely
from numba import njit
from scipy.spatial import ConvexHull, QhullError, cKDTree
from shapely.geometry import Point, Polygon
from shapely.ops import nearest_points

from cropduster.errors import CropdusterError

__all__ = [
    "CoverageError",
    "LloydResult",
    "RadiusState",
    "DistributedStep",
    "DistributedResult",
    "Coverage",
    "lloyd",
    "nearest",
    "cell_centroids",
    "voronoi_cells",
    "distributed_update",
    "distributed_lloyd",
    "warm_up",
]


class CoverageError(CropdusterError, ValueError):
    """Bad input to the coverage computation (names the argument and the problem)."""


# ----------------------------------------------------------------------------- input checks
def _xy(name: str, value: object, min_rows: int = 0) -> np.ndarray:
    arr = np.array(value, dtype=float)  # a copy: inputs are never touched
    if arr.ndim != 2 or arr.shape[1] != 2 or len(arr) < min_rows:
        raise CoverageError(f"{name}: must have shape (n, 2) with n >= {min_rows}, got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise CoverageError(f"{name}: contains NaN or infinite coordinates")
    return arr


def _weights(value: object, n: int) -> np.ndarray:
    w = np.array(value, dtype=float).reshape(-1)
    if w.shape != (n,):
        raise CoverageError(f"weights: must have one value per point ({n}), got {w.shape}")
    if not np.all(np.isfinite(w)):
        raise CoverageError("weights: contain NaN or infinite values")
    return np.maximum(w, 0.0)


def _region(value: object) -> Polygon | None:
    if value is None:
        return None
    if not isinstance(value, shapely.Geometry) or value.geom_type not in ("Polygon", "MultiPolygon"):
        raise CoverageError(f"region: must be a shapely Polygon, got {type(value).__name__}")
    if value.is_empty or not value.is_valid or value.area <= 0:
        raise CoverageError("region: must be a valid polygon with positive area")
    shapely.prepare(value)  # an index for the covers tests of every Lloyd iteration (in place)
    return value


def _size(points: np.ndarray, generators: np.ndarray, region: Polygon | None) -> float:
    """A length scale of the problem (bounding-box diagonal) for relative tolerances."""
    pts = np.vstack([points, generators])
    if region is not None:
        b = region.bounds
        pts = np.vstack([pts, [b[:2], b[2:]]])
    span = np.ptp(pts, axis=0) if len(pts) else np.zeros(2)
    return float(np.hypot(*span)) or 1.0


def _problem(
    points: object, weights: object, generators: object, region: object
) -> tuple[np.ndarray, np.ndarray, np.ndarray, Polygon | None, float]:
    """Checked copies of the inputs, and the problem size (see _size)."""
    pts = _xy("points", points)
    w = _weights(weights, len(pts))
    g = _xy("generators", generators, 1)
    reg = _region(region)
    return pts, w, g, reg, _size(pts, g, reg)


# ----------------------------------------------------------------------------- building blocks
_BRUTE = 128  # up to this many generators a compiled all-distances pass beats a k-d tree


def _assign(points: np.ndarray, generators: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Index of the nearest generator of each point (ties to the lower index) and the squared
    distance to it. Up to _BRUTE generators: every distance, compiled (_brute_nearest). More:
    cKDTree proposes the few nearest candidates, the exact distances decide."""
    n, m = len(generators), len(points)
    if m == 0:
        return np.zeros(0, dtype=np.intp), np.zeros(0)
    if n <= _BRUTE:
        return _brute_nearest(np.ascontiguousarray(points, dtype=float),
                              np.ascontiguousarray(generators, dtype=float))
    _, cand = cKDTree(generators).query(points, k=3)
    cand = np.sort(cand, axis=1)  # lower index first, so argmin breaks ties towards it
    diff = points[:, None, :] - generators[cand]
    d2 = diff[..., 0] ** 2 + diff[..., 1] ** 2
    k = np.argmin(d2, axis=1)
    rows = np.arange(m)
    return cand[rows, k], d2[rows, k]


@njit(cache=True, nogil=True)
def _brute_nearest(points, generators):  # pragma: no cover (compiled)
    """Nearest generator of each point by every distance (dx*dx + dy*dy, as numpy computes it).
    Generators in index order, a strict < keeps the first of equal distances, as argmin does;
    the inner loop runs over points without a branch, so it vectorises."""
    m, n = points.shape[0], generators.shape[0]
    px, py = points[:, 0].copy(), points[:, 1].copy()
    best = np.zeros(m, dtype=np.intp)
    d2 = np.empty(m)
    gx, gy = generators[0, 0], generators[0, 1]
    for p in range(m):
        dx, dy = px[p] - gx, py[p] - gy
        d2[p] = dx * dx + dy * dy
    for j in range(1, n):
        gx, gy = generators[j, 0], generators[j, 1]
        for p in range(m):
            dx, dy = px[p] - gx, py[p] - gy
            d = dx * dx + dy * dy
            closer = d < d2[p]
            d2[p] = d if closer else d2[p]
            best[p] = j if closer else best[p]
    return best, d2


@njit(cache=True, nogil=True)
def _weighted_centroids(points, weights, assignment, generators):  # pragma: no cover (compiled)
    """Weighted centroid of each generator's points, and which cells have weight; the sums run
    point by point in order (those np.bincount forms, with the same round-off). Cells without
    weight keep their generator."""
    n = generators.shape[0]
    mass, sx, sy = np.zeros(n), np.zeros(n), np.zeros(n)
    for p in range(points.shape[0]):
        a, w = assignment[p], weights[p]
        mass[a] += w
        sx[a] += w * points[p, 0]
        sy[a] += w * points[p, 1]
    out = generators.copy()
    has = mass > 0
    for i in range(n):
        if has[i]:
            out[i, 0] = sx[i] / mass[i]
            out[i, 1] = sy[i] / mass[i]
    return out, has


def nearest(points: np.ndarray, generators: np.ndarray) -> np.ndarray:
    """Index of the nearest generator of each point (k, 2) -> (k,); ties to the lower index."""
    return _assign(np.asarray(points, dtype=float), np.asarray(generators, dtype=float))[0]


_nearest = nearest


def _inside(p: np.ndarray, region: Polygon | None, size: float) -> np.ndarray:
    """p itself if the region covers it, else the nearest point of the region nudged inward."""
    if region is None:
        return p
    pt = Point(p)
    if region.covers(pt):
        return p
    q = np.array(nearest_points(region, pt)[0].coords[0])
    d = q - p
    norm = float(np.hypot(*d))
    if norm > 0:
        for eps in (1e-9, 1e-7):
            nudged = q + d / norm * eps * size
            if region.covers(Point(nudged)):
                return nudged
    return q


def _all_inside(g: np.ndarray, region: Polygon | None, size: float,
                edges: np.ndarray | None = None) -> np.ndarray:
    """_inside for every row of g. Rows surely inside (`_edges` given: farther than 1e-7 x size
    from every edge, by a compiled even-odd test) need no shapely call; shapely decides the rest
    in one vectorised covers test, and only the outside ones move."""
    if region is None or len(g) == 0:
        return g
    out = g.copy()
    check = np.arange(len(g))
    if edges is not None:
        check = check[~_surely_inside(np.ascontiguousarray(g, dtype=float), edges, 1e-7 * size)]
        if len(check) == 0:
            return out
    for i in check[~shapely.covers(region, shapely.points(g[check]))]:
        out[i] = _inside(g[i], region, size)
    return out


def _edges(region: Polygon | None) -> np.ndarray | None:
    """Every ring edge of the region (exterior and holes, all parts), (k, 4): x0, y0, x1, y1."""
    if region is None:
        return None
    rows = []
    for poly in getattr(region, "geoms", (region,)):
        for ring in (poly.exterior, *poly.interiors):
            c = np.asarray(ring.coords, dtype=float)[:, :2]
            rows.append(np.hstack([c[:-1], c[1:]]))
    return np.ascontiguousarray(np.vstack(rows))


@njit(cache=True, nogil=True)
def _surely_inside(g, edges, margin):  # pragma: no cover (compiled)
    """Per point: inside the rings by the even-odd rule and farther than `margin` from every
    edge, where a floating-point crossing test cannot err (points it doubts get False)."""
    out = np.zeros(g.shape[0], dtype=np.bool_)
    m2 = margin * margin
    for p in range(g.shape[0]):
        x, y = g[p, 0], g[p, 1]
        inside, clear = False, True
        for e in range(edges.shape[0]):
            x0, y0, x1, y1 = edges[e, 0], edges[e, 1], edges[e, 2], edges[e, 3]
            dx, dy = x1 - x0, y1 - y0
            ll = dx * dx + dy * dy
            t = ((x - x0) * dx + (y - y0) * dy) / ll if ll > 0 else 0.0
            t = min(max(t, 0.0), 1.0)
            ex, ey = x0 + t * dx - x, y0 + t * dy - y
            if ex * ex + ey * ey <= m2:
                clear = False
                break
            if (y0 > y) != (y1 > y) and x < x0 + (y - y0) * dx / dy:
                inside = not inside
        out[p] = clear and inside
    return out


def _centroids(
    points: np.ndarray,
    weights: np.ndarray,
    generators: np.ndarray,
    assignment: np.ndarray,
    region: Polygon | None,
    size: float,
    edges: np.ndarray | None = None,
) -> np.ndarray:
    """Weighted centroid of each cell (zero-weight cells keep their generator), kept in region
    (`edges`: the region's _edges, for the fast inside test)."""
    out, has = _weighted_centroids(points, weights, assignment,
                                   np.ascontiguousarray(generators, dtype=float))
    if region is not None and has.any():
        out[has] = _all_inside(out[has], region, size, edges)
    return out


def _clip(poly: np.ndarray, a: np.ndarray, b: float) -> np.ndarray:
    """Sutherland-Hodgman: the part of a convex polygon (k, 2) with a . x <= b. Per edge p -> q,
    in order: p if it is inside, then the crossing point if the edge crosses the line."""
    if len(poly) == 0:
        return poly
    s = poly @ a - b
    if s.max() <= 0:  # the half-plane holds the whole polygon (a far drone)
        return poly
    q, sq = np.roll(poly, -1, axis=0), np.roll(s, -1)
    cross = ((s < 0) & (0 < sq)) | ((sq < 0) & (0 < s))
    with np.errstate(divide="ignore", invalid="ignore"):
        hit = poly + (q - poly) * (s / (s - sq))[:, None]
    both = np.stack([poly, hit], axis=1).reshape(-1, 2)  # p_0, x_0, p_1, x_1, ...
    return both[np.column_stack([s <= 0, cross]).ravel()]


def voronoi_cells(
    generators: object, region: Polygon | None = None, bounds: tuple[float, float, float, float] | None = None
) -> tuple[Polygon, ...]:
    """Voronoi cells of the generators clipped to `region` (or to the box `bounds`).

    Each cell is the box cut by the bisector half-planes to every other generator (exact
    and independent per cell, so neighbouring cells share their edges), then intersected with
    the region. Coincident generators share a cell."""
    g = _xy("generators", generators, 1)
    region = _region(region)
    if region is not None:
        minx, miny, maxx, maxy = region.bounds
    elif bounds is not None:
        minx, miny, maxx, maxy = (float(v) for v in bounds)
    else:
        raise CoverageError("voronoi_cells: give a region or bounds")
    pad = max(maxx - minx, maxy - miny, 1e-12)
    lo = np.minimum(g.min(axis=0), [minx, miny]) - pad
    hi = np.maximum(g.max(axis=0), [maxx, maxy]) + pad
    box = np.array([[lo[0], lo[1]], [hi[0], lo[1]], [hi[0], hi[1]], [lo[0], hi[1]]])
    clip_to = region if region is not None else shapely.box(minx, miny, maxx, maxy)
    cells = []
    for i, gi in enumerate(g):
        poly = box
        for j, gj in enumerate(g):
            if j == i or np.array_equal(gi, gj):
                continue
            a = gj - gi  # |x - gi| <= |x - gj|  <=>  a . x <= (|gj|^2 - |gi|^2) / 2
            poly = _clip(poly, a, 0.5 * (gj @ gj - gi @ gi))
        cell = Polygon(poly) if len(poly) >= 3 else Polygon()
        cells.append(cell.intersection(clip_to) if not cell.is_empty else cell)
    return tuple(cells)


# ----------------------------------------------------------------------------- centralized
@dataclass(frozen=True)
class LloydResult:
    """Outcome of `lloyd`: final generators, iterations done, energy per configuration, the
    point -> generator assignment, clipped cells (region given, else the points' bounding box)."""

    generators: np.ndarray
    iterations: int
    energy: np.ndarray
    assignment: np.ndarray
    cells: tuple[Polygon, ...]
    converged: bool


def _check_stopping(tol: float, max_iter: int) -> None:
    """Lloyd's stopping rule: max_iter an integer >= 0, tol finite and >= 0."""
    if not (isinstance(max_iter, int) and max_iter >= 0):
        raise CoverageError(f"max_iter = {max_iter!r}: must be an integer >= 0")
    if not (np.isfinite(tol) and tol >= 0):
        raise CoverageError(f"tol = {tol!r}: must be finite and >= 0")


def _iterate(
    pts: np.ndarray,
    w: np.ndarray,
    g: np.ndarray,
    update: Callable[[np.ndarray, np.ndarray], np.ndarray],
    region: Polygon | None,
    size: float,
    *,
    tol: float,
    max_iter: int,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, int, bool]:
    """Lloyd's loop, g <- update(g, assignment), from g moved inside the region, until no generator
    moves more than tol x size or max_iter updates -> (g, assignment, energy, iterations, converged),
    arrays read-only; energy[k] belongs to the k-th configuration."""
    _check_stopping(tol, max_iter)
    g = _all_inside(np.array(g, dtype=float).reshape(-1, 2), region, size)
    assignment, d2 = _assign(pts, g)
    energy = [float(np.sum(w * d2))]
    iterations, converged = 0, False
    while iterations < max_iter:
        new = np.array(update(g, assignment), dtype=float)
        step = float(np.max(np.hypot(*(new - g).T)))
        g = new
        assignment, d2 = _assign(pts, g)
        energy.append(float(np.sum(w * d2)))
        iterations += 1
        if step <= tol * size:
            converged = True
            break
    e = np.array(energy)
    for arr in (g, assignment, e):
        arr.flags.writeable = False
    return g, assignment, e, iterations, converged


def _iterate_compiled(
    pts: np.ndarray, w: np.ndarray, g: np.ndarray, region: Polygon | None, size: float, *,
    tol: float, max_iter: int,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, int, bool]:
    """_iterate with lloyd's centroid update, for up to _BRUTE generators: the loop runs
    compiled (_lloyd_steps) and returns here only when a centroid is not surely inside the
    region, which shapely then projects exactly as _iterate would. Same generators and
    assignments; the energies are summed in a different order (round-off)."""
    _check_stopping(tol, max_iter)
    edges = _edges(region)
    checked = edges is not None
    edges = edges if checked else np.zeros((0, 4))
    g = _all_inside(np.array(g, dtype=float).reshape(-1, 2), region, size, edges if checked else None)
    g = np.ascontiguousarray(g)
    best, d2 = _assign(pts, g)
    energy = np.empty(max_iter + 1)
    energy[0] = float(np.sum(w * d2))
    limit, margin = tol * size, 1e-7 * size
    it, converged = 0, False
    while True:
        g, best, d2, it, status, new, has = _lloyd_steps(
            pts, w, g, best, d2, edges, checked, margin, limit, max_iter, energy, it)
        if status != _DOUBT:
            converged = status == _CONVERGED
            break
        new[has] = _all_inside(new[has], region, size, edges)
        step = float(np.max(np.hypot(*(new - g).T)))
        g = new
        best, d2 = _assign(pts, g)
        it += 1
        energy[it] = float(np.sum(w * d2))
        if step <= limit:
            converged = True
            break
        if it >= max_iter:
            break
    e = energy[: it + 1].copy()
    for arr in (g, best, e):
        arr.flags.writeable = False
    return g, best, e, it, converged


_CONVERGED, _ITERATIONS_DONE, _DOUBT = 0, 1, 2


@njit(cache=True, nogil=True)
def _lloyd_steps(pts, w, g, best, d2, edges, checked, margin, limit,  # pragma: no cover
                 max_iter, energy, it):
    """Lloyd updates from g (inside; best, d2 its assignment) until converged (step <= limit),
    max_iter updates in all, or a centroid that _surely_inside doubts (status _DOUBT: `new`
    holds this update's centroids, `has` the cells with weight; nothing of it applied yet)."""
    n = g.shape[0]
    while it < max_iter:
        new, has = _weighted_centroids(pts, w, best, g)
        if checked:
            sure = _surely_inside(new, edges, margin)
            for i in range(n):
                if has[i] and not sure[i]:
                    return g, best, d2, it, _DOUBT, new, has
        step = 0.0
        for i in range(n):
            step = max(step, math.hypot(new[i, 0] - g[i, 0], new[i, 1] - g[i, 1]))
        g = new
        best, d2 = _brute_nearest(pts, g)
        it += 1
        energy[it] = np.sum(w * d2)
        if step <= limit:
            return g, best, d2, it, _CONVERGED, g, has
    return g, best, d2, it, _ITERATIONS_DONE, g, np.zeros(n, dtype=np.bool_)


def _cells(g: np.ndarray, pts: np.ndarray, region: Polygon | None) -> tuple[Polygon, ...]:
    """The generators' Voronoi cells, clipped to the region or else to the points' bounding box."""
    if region is not None:
        return voronoi_cells(g, region)
    both = np.vstack([pts, g])
    return voronoi_cells(g, bounds=(*both.min(axis=0), *both.max(axis=0)))


def lloyd(
    points: object,
    weights: object,
    generators: object,
    *,
    region: Polygon | None = None,
    tol: float = 1e-6,
    max_iter: int = 500,
    cells: bool = True,
) -> LloydResult:
    """Discrete weighted Lloyd iteration from `generators` (n, 2) over `points` (m, 2).

    Stops when every generator moved by at most tol x (bounding-box diagonal of points,
    generators and region), or after max_iter updates. `cells=False` skips building polygons."""
    pts, w, g, reg, size = _problem(points, weights, generators, region)
    if 0 < len(g) <= _BRUTE and len(pts):
        g, assignment, e, iterations, converged = _iterate_compiled(
            pts, w, g, reg, size, tol=tol, max_iter=max_iter)
    else:
        edges = _edges(reg)
        g, assignment, e, iterations, converged = _iterate(
            pts,
            w,
            g,
            lambda g, assignment: _centroids(pts, w, g, assignment, reg, size, edges),
            reg,
            size,
            tol=tol,
            max_iter=max_iter,
        )
    polys = _cells(g, pts, reg) if cells else ()
    return LloydResult(g, iterations, e, assignment, polys, converged)


def cell_centroids(
    points: object, weights: object, generators: object, *, region: Polygon | None = None
) -> np.ndarray:
    """One Lloyd update: the weighted centroid of each generator's current cell (the paper's
    goal p-bar_i for drone i), zero-weight cells keeping their generator, kept inside region."""
    return lloyd(points, weights, generators, region=region, max_iter=1, tol=0.0, cells=False).generators


# ----------------------------------------------------------------------------- distributed
def _radius_defaults(initial_radius: float | None, delta_r: float | None, size: float) -> tuple[float, float]:
    """None -> 2 % of the problem size for R_0, and R_0 / 2 for delta_r."""
    r0 = 0.02 * size if initial_radius is None else float(initial_radius)
    return r0, (0.5 * r0 if delta_r is None else float(delta_r))


@dataclass(frozen=True)
class RadiusState:
    """Per-drone communication radius R_i and how many updates in a row it stayed unchanged."""

    radius: np.ndarray
    unchanged: np.ndarray

    @classmethod
    def initial(cls, n: int, initial_radius: float) -> RadiusState:
        if not (np.isfinite(initial_radius) and initial_radius > 0):
            raise CoverageError(f"initial_radius = {initial_radius!r}: must be > 0")
        return cls(np.full(n, float(initial_radius)), np.zeros(n, dtype=int))


@dataclass(frozen=True)
class DistributedStep:
    """One distributed goal update: goals, the radius each drone used, the sensors it read
    (communication cost), the doubling rounds it needed, the assignment of points (-1: no
    drone claimed it) and the state to carry to the next update."""

    goals: np.ndarray
    radius: np.ndarray
    sensors_read: np.ndarray
    rounds: np.ndarray
    assignment: np.ndarray
    state: RadiusState


@njit(cache=True, nogil=True)
def _local_cell(i, pts, w, g, radius, hull, exact):  # pragma: no cover (compiled)
    """Drone i's view within `radius`: how many sensors it sees, which points are of its own
    cell (nearest among the drones it sees, ties to the lower index as _nearest), the distance
    d_i that the stopping rule R > 2 d_i tests, and its cell's weight and weighted x, y sums
    (point by point in order, as lloyd's centroids).

    rule "paper" (exact=False): d_i = farthest sensor of its cell (as printed; with R below ~3
    sensor spacings a cell can stop early and miss sensors). rule "exact": d_i = farthest point
    of its local continuous cell (bisectors to the drones it knows, cut to the sensors' convex
    hull); then no unknown drone can touch the cell and every sensor of the true cell is within
    R/2 -- the goal equals the centralized one (Cortes et al.'s condition)."""
    m, n = pts.shape[0], g.shape[0]
    gx, gy = g[i, 0], g[i, 1]
    d_g = np.empty(n)
    known = np.empty(n, dtype=np.intp)
    nk = 0
    for j in range(n):
        d_g[j] = math.hypot(g[j, 0] - gx, g[j, 1] - gy)
        if d_g[j] <= radius:  # ascending, contains i
            known[nk] = j
            nk += 1
    px, py = pts[:, 0].copy(), pts[:, 1].copy()
    lo, best = np.full(m, np.inf), np.full(m, -1, dtype=np.intp)
    for q in range(nk):  # nearest known drone of every point: branch-free, so it vectorises
        j = known[q]
        hx, hy = g[j, 0], g[j, 1]
        for p in range(m):
            dx, dy = px[p] - hx, py[p] - hy
            d = dx * dx + dy * dy
            closer = d < lo[p]  # strict: the first (lowest) index keeps a tie
            lo[p] = d if closer else lo[p]
            best[p] = j if closer else best[p]
    mine = np.zeros(m, dtype=np.bool_)
    seen, far = 0, 0.0
    mass, sx, sy = 0.0, 0.0, 0.0
    for p in range(m):
        x, y = px[p], py[p]
        d_s = math.hypot(x - gx, y - gy)
        if d_s > radius:
            continue
        seen += 1
        if best[p] == i:
            mine[p] = True
            far = max(far, d_s)
            mass += w[p]
            sx += w[p] * x
            sy += w[p] * y
    if not exact:
        reach = far if mine.any() else np.inf
    else:
        apart = np.empty(nk, dtype=np.intp)
        na = 0
        for q in range(nk):
            j = known[q]
            if g[j, 0] != gx or g[j, 1] != gy:  # coincident drones share a cell (no bisector)
                apart[na] = j
                na += 1
        others = apart[:na].copy()
        for q in range(1, na):  # stable insertion sort by distance (a handful of drones)
            j, v = others[q], d_g[others[q]]
            r = q - 1
            while r >= 0 and d_g[others[r]] > v:
                others[r + 1] = others[r]
                r -= 1
            others[r + 1] = j
        reach = _cell_reach(hull, g, i, others, d_g)
    return seen, mine, reach, mass, sx, sy


@njit(cache=True, nogil=True)
def _cell_reach(hull, g, i, others, d_g):  # pragma: no cover (compiled)
    """Farthest point from g_i of the hull cut by the bisectors to `others` (nearest first):
    Sutherland-Hodgman as _clip, compiled. A point closer to g_i than d_ij / 2 is on g_i's side
    of their bisector, so once the cell is that small, that drone and every farther one cut
    nothing and are skipped. (The polygon and its cut share one buffer, `cur` naming the
    polygon: swapping arrays instead took numba four times as long to compile.)"""
    k = hull.shape[0]
    cap = k + others.shape[0] + 2  # each cut adds at most one vertex
    buf = np.empty((2, 2, cap))  # [polygon or cut][x or y][vertex]
    for v in range(k):
        buf[0, 0, v], buf[0, 1, v] = hull[v, 0], hull[v, 1]
    gx, gy = g[i, 0], g[i, 1]
    cur = 0
    reach = 0.0
    for v in range(k):
        reach = max(reach, math.hypot(buf[0, 0, v] - gx, buf[0, 1, v] - gy))
    for q in range(others.shape[0]):
        j = others[q]
        if 2.0 * reach < d_g[j] or k == 0:
            break
        ax, ay = g[j, 0] - gx, g[j, 1] - gy
        b = 0.5 * ((g[j, 0] * g[j, 0] + g[j, 1] * g[j, 1]) - (gx * gx + gy * gy))
        nxt = 1 - cur
        m = 0
        for v in range(k):
            w = v + 1 if v + 1 < k else 0
            pxv, pyv, pxw, pyw = buf[cur, 0, v], buf[cur, 1, v], buf[cur, 0, w], buf[cur, 1, w]
            sp = pxv * ax + pyv * ay - b
            sq = pxw * ax + pyw * ay - b
            if sp <= 0:
                buf[nxt, 0, m], buf[nxt, 1, m] = pxv, pyv
                m += 1
            if (sp < 0 < sq) or (sq < 0 < sp):
                r = sp / (sp - sq)
                buf[nxt, 0, m], buf[nxt, 1, m] = pxv + (pxw - pxv) * r, pyv + (pyw - pyv) * r
                m += 1
        cur, k = nxt, m
        reach = 0.0
        for v in range(k):
            reach = max(reach, math.hypot(buf[cur, 0, v] - gx, buf[cur, 1, v] - gy))
    return reach


def _hull(pts: np.ndarray) -> np.ndarray:
    """Convex hull vertices of the points (a padded box when they are degenerate)."""
    if len(pts) >= 3:
        try:
            h = ConvexHull(pts)
            return pts[h.vertices]
        except QhullError:
            pass
    lo, hi = pts.min(axis=0) - 1e-9, pts.max(axis=0) + 1e-9
    return np.array([[lo[0], lo[1]], [hi[0], lo[1]], [hi[0], hi[1]], [lo[0], hi[1]]])


def distributed_update(
    points: object,
    weights: object,
    generators: object,
    state: RadiusState | None = None,
    *,
    initial_radius: float | None,
    delta_r: float | None,
    region: Polygon | None = None,
    patience: int = 3,
    rule: str = "exact",
) -> DistributedStep:
    """The paper's distributed goal update from the drones' positions `generators`.

    Each drone i starts from its carried R_i (or `initial_radius`), reads the sensors and drones
    within R_i, forms its cell, and doubles R_i until R_i > 2 d_i (or R_i covers everything),
    d_i as `rule` says (see _local_cell: "exact", the default, guarantees the centralized goal;
    "paper" uses the farthest sensor of the cell, as printed). After `patience` (3) updates in a
    row without doubling, R_i is decreased by delta_r (not below initial_radius) for the next
    update."""
    pts, w, g, reg, size = _problem(points, weights, generators, region)
    initial_radius, delta_r = _radius_defaults(initial_radius, delta_r, size)
    return _distributed_update(pts, w, g, state, reg, size, _hull_of(pts), initial_radius,
                               delta_r, patience, rule)


def _hull_of(pts: np.ndarray) -> np.ndarray:
    return _hull(pts) if len(pts) else np.zeros((0, 2))


def _distributed_update(
    pts: np.ndarray,
    w: np.ndarray,
    g: np.ndarray,
    state: RadiusState | None,
    reg: Polygon | None,
    size: float,
    hull: np.ndarray,
    initial_radius: float,
    delta_r: float,
    patience: int,
    rule: str,
    edges: np.ndarray | None = None,
) -> DistributedStep:
    """distributed_update on checked inputs, with the points' convex hull (and the region's
    _edges) given: Lloyd's loop computes them once, the points do not move."""
    n = len(g)
    if not (np.isfinite(delta_r) and delta_r > 0):
        raise CoverageError(f"delta_r = {delta_r!r}: must be > 0")
    st = state if state is not None else RadiusState.initial(n, initial_radius)
    if len(st.radius) != n:
        raise CoverageError(f"state: has {len(st.radius)} radii for {n} generators")
    if rule not in ("exact", "paper"):
        raise CoverageError(f"rule = {rule!r}: must be 'exact' or 'paper'")
    everything = np.vstack([pts, g])
    reach = float(np.hypot(*np.ptp(everything, axis=0)))  # a radius that sees every sensor/drone
    goals = g.copy()
    used = np.empty(n)
    read = np.zeros(n, dtype=int)
    rounds = np.zeros(n, dtype=int)
    assignment = np.full(len(pts), -1, dtype=int)
    new_radius = np.empty(n)
    new_unchanged = np.empty(n, dtype=int)
    exact = rule == "exact"
    centroids = np.zeros((n, 2))
    heavy = np.zeros(n, dtype=bool)
    for i in range(n):
        r = float(st.radius[i])
        k = 1
        while True:
            seen, mine, d_i, mass, sx, sy = _local_cell(i, pts, w, g, r, hull, exact)
            if r > 2.0 * d_i or r > reach:
                break
            r *= 2.0
            k += 1
        used[i], read[i], rounds[i] = r, seen, k
        assignment[mine] = i
        if mass > 0:
            centroids[i] = sx / mass, sy / mass
            heavy[i] = True
        grew = k > 1
        count = 0 if grew else int(st.unchanged[i]) + 1
        if count >= patience:
            new_radius[i] = max(r - float(delta_r), float(initial_radius))
            count = 0
        else:
            new_radius[i] = r
        new_unchanged[i] = count
    goals[heavy] = _all_inside(centroids[heavy], reg, size, edges)
    for arr in (goals, used, read, rounds, assignment, new_radius, new_unchanged):
        arr.flags.writeable = False
    return DistributedStep(goals, used, read, rounds, assignment, RadiusState(new_radius, new_unchanged))


@dataclass(frozen=True)
class DistributedResult(LloydResult):
    """Outcome of `distributed_lloyd`: a LloydResult plus the communication cost
    (`sensors_read`: total sensor readings per drone over all iterations) and the final state."""

    sensors_read: np.ndarray
    state: RadiusState
    steps: tuple[DistributedStep, ...] = field(repr=False, default=())


def distributed_lloyd(
    points: object,
    weights: object,
    generators: object,
    *,
    initial_radius: float | None = None,
    delta_r: float | None = None,
    region: Polygon | None = None,
    state: RadiusState | None = None,
    tol: float = 1e-6,
    max_iter: int = 500,
    patience: int = 3,
    rule: str = "exact",
    cells: bool = True,
) -> DistributedResult:
    """Lloyd's iteration where every update is `distributed_update` (radius state carried from
    update to update and returned in `.state` for the next call). Same stopping rule as lloyd."""
    pts, w, g, reg, size = _problem(points, weights, generators, region)
    initial_radius, delta_r = _radius_defaults(initial_radius, delta_r, size)
    steps: list[DistributedStep] = []
    hull = _hull_of(pts)
    edges = _edges(reg)

    def update(g: np.ndarray, _assignment: np.ndarray) -> np.ndarray:
        step = _distributed_update(pts, w, g, steps[-1].state if steps else state, reg, size,
                                   hull, initial_radius, delta_r, patience, rule, edges)
        steps.append(step)
        return step.goals

    g, assignment, e, iterations, converged = _iterate(
        pts, w, g, update, reg, size, tol=tol, max_iter=max_iter
    )
    if steps:
        st = steps[-1].state
    else:
        st = state if state is not None else RadiusState.initial(len(g), initial_radius)
    read = np.zeros(len(g), dtype=int)
    for step in steps:
        read += step.sensors_read
    read.flags.writeable = False
    polys = _cells(g, pts, reg) if cells else ()
    return DistributedResult(g, iterations, e, assignment, polys, converged, read, st, tuple(steps))


class Coverage:
    """CVT goals from a density, update after update: centralized `lloyd`, or `distributed_lloyd`
    with each drone's radius state R_i carried across updates (also while a drone sits an
    update out, as the paper's R_i). `max_iter=1, tol=0` takes one update (the cell centroids);
    the defaults run Lloyd to convergence from the current positions. `count` drones in all."""

    def __init__(
        self,
        *,
        count: int,
        distributed: bool = False,
        initial_radius: float | None = None,
        delta_r: float | None = None,
        region: Polygon | None = None,
        patience: int = 3,
        rule: str = "exact",
        max_iter: int = 500,
        tol: float = 1e-6,
    ) -> None:
        self.distributed = bool(distributed)
        self.region = _region(region)
        self.initial_radius = initial_radius
        self.delta_r = delta_r
        self.patience = int(patience)
        self.rule = rule
        self.max_iter = max_iter
        self.tol = tol
        self.count = int(count)
        self.state: RadiusState | None = None  # every drone's, once the first update ran
        self.last: LloydResult | None = None  # the last update's result (a DistributedResult)

    def goals(self, points: object, weights: object, positions: object,
              members: object | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Goals of the member drones (k, 2: all `count` when `members` is None) from their
        positions, and the sensors each drone read for them (count,: 0 for the others; the
        centralized variant counts every point once per Lloyd iteration for every member)."""
        pos = np.asarray(positions, dtype=float).reshape(-1, 2)  # members are checked below
        if len(pos) != self.count:
            raise CoverageError(f"positions: {len(pos)} drones, the coverage has {self.count}")
        idx = (np.arange(self.count) if members is None
               else np.flatnonzero(np.asarray(members, dtype=bool)))
        read = np.zeros(self.count, dtype=int)
        if not self.distributed:
            res = lloyd(points, weights, pos[idx], region=self.region, tol=self.tol,
                        max_iter=self.max_iter, cells=False)
            self.last = res
            read[idx] = len(res.assignment) * max(res.iterations, 1)
            return np.array(res.generators, dtype=float), read
        st = None if self.state is None else RadiusState(self.state.radius[idx],
                                                         self.state.unchanged[idx])
        res = distributed_lloyd(
            points, weights, pos[idx], initial_radius=self.initial_radius, delta_r=self.delta_r,
            region=self.region, state=st, tol=self.tol, max_iter=self.max_iter,
            patience=self.patience, rule=self.rule, cells=False)
        if self.state is None and len(idx) == self.count:
            self.state = res.state
        else:
            if self.state is None:
                self.state = RadiusState.initial(self.count, self._r0(points, pos[idx]))
            radius, unchanged = self.state.radius.copy(), self.state.unchanged.copy()
            radius[idx], unchanged[idx] = res.state.radius, res.state.unchanged
            self.state = RadiusState(radius, unchanged)
        self.last = res
        read[idx] = res.sensors_read
        return np.array(res.generators, dtype=float), read

    def _r0(self, points: object, generators: np.ndarray) -> float:
        """The R_0 distributed_lloyd starts from for these generators (see _radius_defaults)."""
        pts = _xy("points", points)
        return _radius_defaults(self.initial_radius, self.delta_r,
                                _size(pts, generators, self.region))[0]


def warm_up() -> None:
    """Load the compiled kernels now (numba compiles them on first call, or loads them from its
    disk cache: 0.1-1 s), so that a service pays it before its clock starts, not at the first
    goal update in flight. The tiny problems take the real calls' argument types."""
    region = Polygon([(0, 0), (1, 0), (1, 1), (0, 1)])
    pts, w = np.array([[0.1, 0.1], [0.9, 0.9], [0.5, 0.2], [0.2, 0.7]]), np.ones(4)
    lloyd(pts, w, [[0.2, 0.2], [0.8, 0.8]], region=region, cells=False, max_iter=2)
    lloyd(pts, w, [[0.2, 0.2], [0.8, 0.8]], cells=False, max_iter=2)
    g = np.array([[0.2, 0.2], [0.8, 0.8]])
    _distributed_update(pts, w, g, None, region, 1.5, _hull_of(pts), 0.1, 0.05, 3, "exact",
                        _edges(region))
