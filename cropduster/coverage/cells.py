"""Voronoi cells and what Lloyd's loop does with them: the nearest generator of every point (ties
to the lower index), weighted centroids kept inside the region, and the cells clipped to the
region (or a box)."""

from __future__ import annotations

import numpy as np
import shapely
from scipy.spatial import cKDTree
from shapely.geometry import Point, Polygon
from shapely.ops import nearest_points

from cropduster.coverage.inputs import CoverageError, check_region, check_xy
from cropduster.coverage.kernels import brute_nearest, surely_inside, weighted_centroids

__all__ = [
    "BRUTE",
    "assign",
    "nearest",
    "keep_inside",
    "keep_all_inside",
    "region_edges",
    "centroids",
    "voronoi_cells",
    "clipped_cells",
]


BRUTE = 128  # up to this many generators a compiled all-distances pass beats a k-d tree


def assign(points: np.ndarray, generators: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Index of the nearest generator of each point (ties to the lower index) and the squared
    distance to it. Up to BRUTE generators: every distance, compiled (brute_nearest). More:
    cKDTree proposes the few nearest candidates, the exact distances decide."""
    n, m = len(generators), len(points)
    if m == 0:
        return np.zeros(0, dtype=np.intp), np.zeros(0)
    if n <= BRUTE:
        return brute_nearest(
            np.ascontiguousarray(points, dtype=float), np.ascontiguousarray(generators, dtype=float)
        )
    _, cand = cKDTree(generators).query(points, k=3)
    cand = np.sort(cand, axis=1)  # lower index first, so argmin breaks ties towards it
    diff = points[:, None, :] - generators[cand]
    d2 = diff[..., 0] ** 2 + diff[..., 1] ** 2
    k = np.argmin(d2, axis=1)
    rows = np.arange(m)
    return cand[rows, k], d2[rows, k]


def nearest(points: np.ndarray, generators: np.ndarray) -> np.ndarray:
    """Index of the nearest generator of each point (k, 2) -> (k,); ties to the lower index."""
    return assign(np.asarray(points, dtype=float), np.asarray(generators, dtype=float))[0]


def keep_inside(p: np.ndarray, region: Polygon | None, size: float) -> np.ndarray:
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


def keep_all_inside(
    g: np.ndarray, region: Polygon | None, size: float, edges: np.ndarray | None = None
) -> np.ndarray:
    """keep_inside for every row of g. Rows surely inside (`region_edges` given: farther than 1e-7 x size
    from every edge, by a compiled even-odd test) need no shapely call; shapely decides the rest
    in one vectorised covers test, and only the outside ones move."""
    if region is None or len(g) == 0:
        return g
    out = g.copy()
    check = np.arange(len(g))
    if edges is not None:
        check = check[~surely_inside(np.ascontiguousarray(g, dtype=float), edges, 1e-7 * size)]
        if len(check) == 0:
            return out
    for i in check[~shapely.covers(region, shapely.points(g[check]))]:
        out[i] = keep_inside(g[i], region, size)
    return out


def region_edges(region: Polygon | None) -> np.ndarray | None:
    """Every ring edge of the region (exterior and holes, all parts), (k, 4): x0, y0, x1, y1."""
    if region is None:
        return None
    rows = []
    for poly in getattr(region, "geoms", (region,)):
        for ring in (poly.exterior, *poly.interiors):
            c = np.asarray(ring.coords, dtype=float)[:, :2]
            rows.append(np.hstack([c[:-1], c[1:]]))
    return np.ascontiguousarray(np.vstack(rows))


def centroids(
    points: np.ndarray,
    weights: np.ndarray,
    generators: np.ndarray,
    assignment: np.ndarray,
    region: Polygon | None,
    size: float,
    edges: np.ndarray | None = None,
) -> np.ndarray:
    """Weighted centroid of each cell (zero-weight cells keep their generator), kept in region
    (`edges`: the region's region_edges, for the fast inside test)."""
    out, has = weighted_centroids(points, weights, assignment, np.ascontiguousarray(generators, dtype=float))
    if region is not None and has.any():
        out[has] = keep_all_inside(out[has], region, size, edges)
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
    g = check_xy("generators", generators, 1)
    region = check_region(region)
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


def clipped_cells(g: np.ndarray, pts: np.ndarray, region: Polygon | None) -> tuple[Polygon, ...]:
    """The generators' Voronoi cells, clipped to the region or else to the points' bounding box."""
    if region is not None:
        return voronoi_cells(g, region)
    both = np.vstack([pts, g])
    return voronoi_cells(g, bounds=(*both.min(axis=0), *both.max(axis=0)))
