"""Centralized coverage: the discrete weighted Lloyd iteration (`lloyd`), its generic loop and
its compiled loop (same generators and assignments), and one Lloyd update (`cell_centroids`)."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from shapely.geometry import Polygon

from cropduster.coverage.cells import (
    BRUTE,
    assign,
    centroids,
    clipped_cells,
    keep_all_inside,
    region_edges,
)
from cropduster.coverage.inputs import CoverageError, checked_problem
from cropduster.coverage.kernels import CONVERGED, DOUBT, lloyd_steps

__all__ = ["LloydResult", "check_stopping", "iterate", "iterate_compiled", "lloyd", "cell_centroids"]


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


def check_stopping(tol: float, max_iter: int) -> None:
    """Lloyd's stopping rule: max_iter an integer >= 0, tol finite and >= 0."""
    if not (isinstance(max_iter, int) and max_iter >= 0):
        raise CoverageError(f"max_iter = {max_iter!r}: must be an integer >= 0")
    if not (np.isfinite(tol) and tol >= 0):
        raise CoverageError(f"tol = {tol!r}: must be finite and >= 0")


def iterate(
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
    check_stopping(tol, max_iter)
    g = keep_all_inside(np.array(g, dtype=float).reshape(-1, 2), region, size)
    assignment, d2 = assign(pts, g)
    energy = [float(np.sum(w * d2))]
    iterations, converged = 0, False
    while iterations < max_iter:
        new = np.array(update(g, assignment), dtype=float)
        step = float(np.max(np.hypot(*(new - g).T)))
        g = new
        assignment, d2 = assign(pts, g)
        energy.append(float(np.sum(w * d2)))
        iterations += 1
        if step <= tol * size:
            converged = True
            break
    e = np.array(energy)
    for arr in (g, assignment, e):
        arr.flags.writeable = False
    return g, assignment, e, iterations, converged


def iterate_compiled(
    pts: np.ndarray,
    w: np.ndarray,
    g: np.ndarray,
    region: Polygon | None,
    size: float,
    *,
    tol: float,
    max_iter: int,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, int, bool]:
    """iterate with lloyd's centroid update, for up to BRUTE generators: the loop runs
    compiled (lloyd_steps) and returns here only when a centroid is not surely inside the
    region, which shapely then projects exactly as iterate would. Same generators and
    assignments; the energies are summed in a different order (round-off)."""
    check_stopping(tol, max_iter)
    edges = region_edges(region)
    checked = edges is not None
    edges = edges if checked else np.zeros((0, 4))
    g = keep_all_inside(np.array(g, dtype=float).reshape(-1, 2), region, size, edges if checked else None)
    g = np.ascontiguousarray(g)
    best, d2 = assign(pts, g)
    energy = np.empty(max_iter + 1)
    energy[0] = float(np.sum(w * d2))
    limit, margin = tol * size, 1e-7 * size
    it, converged = 0, False
    while True:
        g, best, d2, it, status, new, has = lloyd_steps(
            pts, w, g, best, d2, edges, checked, margin, limit, max_iter, energy, it
        )
        if status != DOUBT:
            converged = status == CONVERGED
            break
        new[has] = keep_all_inside(new[has], region, size, edges)
        step = float(np.max(np.hypot(*(new - g).T)))
        g = new
        best, d2 = assign(pts, g)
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
    pts, w, g, reg, size = checked_problem(points, weights, generators, region)
    if 0 < len(g) <= BRUTE and len(pts):
        g, assignment, e, iterations, converged = iterate_compiled(
            pts, w, g, reg, size, tol=tol, max_iter=max_iter
        )
    else:
        edges = region_edges(reg)
        g, assignment, e, iterations, converged = iterate(
            pts,
            w,
            g,
            lambda g, assignment: centroids(pts, w, g, assignment, reg, size, edges),
            reg,
            size,
            tol=tol,
            max_iter=max_iter,
        )
    polys = clipped_cells(g, pts, reg) if cells else ()
    return LloydResult(g, iterations, e, assignment, polys, converged)


def cell_centroids(
    points: object, weights: object, generators: object, *, region: Polygon | None = None
) -> np.ndarray:
    """One Lloyd update: the weighted centroid of each generator's current cell (the paper's
    goal p-bar_i for drone i), zero-weight cells keeping their generator, kept inside region."""
    return lloyd(points, weights, generators, region=region, max_iter=1, tol=0.0, cells=False).generators
