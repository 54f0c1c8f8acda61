"""Coarse sampling of a dense density for the CVT: node weights summed per adaptive cell.

The estimator's density lives on every model-grid node inside the field (~16k nodes on 129^2),
far more points than the coverage needs where the density is small, and as many as it needs
where it is concentrated (a young plume carries 99.9 % of its mass on ~2k nodes, with 16 drones'
Voronoi cells only a few nodes wide). `CoarseSampler` bins the fixed points (the nodes) into a
quadtree of square cells (level L: `cell` x 2^L, nested) and splits a cell while it holds more
than `max_fraction` of the total weight, down to single nodes. Each leaf becomes one point at
its weighted centroid carrying its total weight. So:
- the total weight (the mass) and the first moment are exactly those of the dense points;
- no point carries more than `max_fraction` of the mass unless it is one node already, so the
  mass a Voronoi boundary can put on the wrong side is a few leaves of at most that fraction,
  moved by at most one leaf diagonal (small leaves where the density is large);
- the point count is bounded by ~4 / max_fraction plus the coarsest level's cells.
A leaf of zero weight sits at the mean of its points.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

__all__ = ["CoarseSampler", "warm_up"]


class CoarseSampler:
    """Fixed points (k, 2) binned into nested square cells of side `cell` x 2^L, L = 0..levels,
    from `origin`; `sample(weights)` -> (points (c, 2), weights (c,)), one per leaf."""

    def __init__(
        self,
        points: np.ndarray,
        cell: float,
        levels: int,
        *,
        max_fraction: float,
        origin: tuple[float, float] = (0.0, 0.0),
    ) -> None:
        pts = np.asarray(points, dtype=float).reshape(-1, 2)
        if not (math.isfinite(cell) and cell > 0):
            raise ValueError(f"cell = {cell!r}: must be a finite positive length")
        if not (isinstance(levels, int) and levels >= 0):
            raise ValueError(f"levels = {levels!r}: must be an integer >= 0")
        if not (0 < max_fraction <= 1):
            raise ValueError(f"max_fraction = {max_fraction!r}: must be in (0, 1]")
        self.cell, self.levels, self.max_fraction = float(cell), levels, float(max_fraction)
        ij = np.floor((pts - np.asarray(origin, dtype=float)) / cell).astype(np.int64)
        ij -= ij.min(axis=0) if len(ij) else 0
        keys = []  # per level: the cell of each point, offset so that every cell
        offset = 0  # of every level has its own index in [0, self._total)
        for lev in range(levels + 1):
            c = ij >> lev
            ncols = int(c[:, 0].max(initial=0)) + 1
            keys.append(offset + c[:, 1] * ncols + c[:, 0])
            offset += ncols * (int(c[:, 1].max(initial=0)) + 1)
        self._keys = np.ascontiguousarray(np.array(keys, dtype=np.int64).reshape(levels + 1, -1))
        self._total = offset
        self._x, self._y = pts[:, 0].copy(), pts[:, 1].copy()

    def sample(self, weights: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """One point per leaf: the weighted centroid of its points and their summed weight
        (negative weights count as zero, as in the CVT)."""
        w = np.maximum(np.asarray(weights, dtype=float).reshape(-1), 0.0)
        if w.shape != self._x.shape:
            raise ValueError(f"weights: {w.shape[0]} values for {self._x.shape[0]} points")
        limit = self.max_fraction * float(np.sum(w))
        count, mass, sx, sy, x, y = _leaf_sums(self._keys, w, self._x, self._y, limit, self._total)
        used = np.flatnonzero(count)
        mass, sx, sy, n = mass[used], sx[used], sy[used], count[used]
        mx, my = x[used] / n, y[used] / n
        has = mass > 0
        safe = np.where(has, mass, 1.0)
        pts = np.column_stack([np.where(has, sx / safe, mx), np.where(has, sy / safe, my)])
        return pts, mass


@njit(cache=True, nogil=True)
def _leaf_sums(keys, w, px, py, limit, total):  # pragma: no cover (compiled)
    """Split from the coarsest level down while a cell's weight exceeds `limit` (what is still
    unsplit at level 0 stays one cell), then per leaf: point count, weight, weighted x and y
    sums, plain x and y sums. Every sum runs point by point in order, as np.bincount's."""
    levels, k = keys.shape[0] - 1, keys.shape[1]
    leaf = keys[0].copy()
    split = np.ones(k, dtype=np.bool_)  # points whose cells at the level above were split
    cell_mass = np.zeros(total)  # the levels' cells have disjoint indices: no reset needed
    for lev in range(levels, 0, -1):
        for p in range(k):
            if split[p]:
                cell_mass[keys[lev, p]] += w[p]
        for p in range(k):
            if split[p] and cell_mass[keys[lev, p]] <= limit:
                leaf[p] = keys[lev, p]
                split[p] = False
    count = np.zeros(total, dtype=np.int64)
    mass, sx, sy = np.zeros(total), np.zeros(total), np.zeros(total)
    x, y = np.zeros(total), np.zeros(total)
    for p in range(k):
        c = leaf[p]
        count[c] += 1
        mass[c] += w[p]
        sx[c] += w[p] * px[p]
        sy[c] += w[p] * py[p]
        x[c] += px[p]
        y[c] += py[p]
    return count, mass, sx, sy, x, y


def warm_up() -> None:
    """Load the compiled leaf sums now rather than at the first sample in flight (see
    cropduster.coverage.warm_up)."""
    pts = np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 1.0], [1.0, 1.0]])
    CoarseSampler(pts, 1.0, 1, max_fraction=0.5).sample(np.ones(4))
