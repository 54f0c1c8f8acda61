"""The as-applied coverage: seconds of full-rate spray each cell of the field received.

Built from where each drone was and what its pump did (the vehicle's own report, not the
command): at each step, a drone spraying a fraction f for dt seconds adds f x dt to every cell
whose centre lies within the footprint radius of it. A grid the size of the mission's model grid
(60 x 45 on the demo field): a step costs a few microseconds a drone.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from cropduster.web.state import Grid

__all__ = ["AppliedCoverage"]


class AppliedCoverage:
    """A coverage grid over ``bounds`` (xmin, ymin, xmax, ymax) of ``shape`` (ny, nx) cells,
    painted by discs of ``radius_m``; ``inside`` masks the cells in the field (others None)."""

    def __init__(
        self,
        bounds: Sequence[float],
        shape: tuple[int, int],
        radius_m: float,
        inside: np.ndarray | None = None,
    ) -> None:
        self.bounds = tuple(float(b) for b in bounds)
        ny, nx = shape
        xmin, ymin, xmax, ymax = self.bounds
        self.dx, self.dy = (xmax - xmin) / nx, (ymax - ymin) / ny
        self.xc = xmin + (np.arange(nx) + 0.5) * self.dx
        self.yc = ymin + (np.arange(ny) + 0.5) * self.dy
        self.r = float(radius_m)
        self.values = np.zeros((ny, nx))
        self.inside = np.ones((ny, nx), dtype=bool) if inside is None else np.asarray(inside, bool)

    def add(self, positions_m: np.ndarray, fractions: Sequence[float], dt_s: float) -> None:
        """One step: each drone at positions_m[i] spraying fractions[i] for dt_s seconds."""
        for (x, y), f in zip(np.asarray(positions_m, dtype=float).reshape(-1, 2), fractions, strict=True):
            if not (f > 0 and np.isfinite(x) and np.isfinite(y)):
                continue
            i0, i1 = np.searchsorted(self.xc, [x - self.r, x + self.r])
            j0, j1 = np.searchsorted(self.yc, [y - self.r, y + self.r])
            if i0 >= i1 or j0 >= j1:
                continue
            d2 = (self.xc[i0:i1][None, :] - x) ** 2 + (self.yc[j0:j1][:, None] - y) ** 2
            self.values[j0:j1, i0:i1] += np.where(d2 <= self.r * self.r, float(f) * dt_s, 0.0)

    def copy_values(self) -> np.ndarray:
        return self.values.copy()

    def grid(self, values: np.ndarray | None = None) -> Grid:
        """The coverage (or a copy of it taken earlier) as a Grid, None outside the field."""
        v = self.values if values is None else values
        return Grid.from_array(np.where(self.inside, v, np.nan), self.bounds, digits=2)
