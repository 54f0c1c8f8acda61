"""The node grid of the field: x_i = i*width/nx, y_j = j*height/ny (model length units).

Arrays on the grid have shape (ny + 1, nx + 1) and values[j, i] sits at (x_i, y_j), like
numpy.meshgrid in 'xy' order. Integrals use the trapezoid rule, which is what the Neumann
operator conserves exactly.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np

from cropduster.errors import ConfigError
from cropduster.validate import positive


@dataclass(frozen=True)
class Grid:
    """A rectangle [0, width] x [0, height] with (nx + 1) x (ny + 1) nodes."""

    nx: int
    ny: int
    width: float = 1.0
    height: float = 1.0

    def __post_init__(self) -> None:
        for name in ("nx", "ny"):
            v = getattr(self, name)
            if not isinstance(v, (int, np.integer)) or isinstance(v, bool) or v < 2:
                raise ConfigError(name, v, "must be an integer >= 2 (cells along the axis)")
        for name in ("width", "height"):
            positive(name, getattr(self, name))

    @property
    def hx(self) -> float:
        """Cell width along x."""
        return self.width / self.nx

    @property
    def hy(self) -> float:
        """Cell height along y."""
        return self.height / self.ny

    @property
    def shape(self) -> tuple[int, int]:
        """Node array shape (ny + 1, nx + 1)."""
        return (self.ny + 1, self.nx + 1)

    @cached_property
    def x(self) -> np.ndarray:
        """Node x coordinates, (ny + 1, nx + 1)."""
        return self._mesh[0]

    @cached_property
    def y(self) -> np.ndarray:
        """Node y coordinates, (ny + 1, nx + 1)."""
        return self._mesh[1]

    @cached_property
    def _mesh(self) -> tuple[np.ndarray, np.ndarray]:
        """The node coordinates (x, y), built once."""
        xs = np.arange(self.nx + 1) * self.hx
        ys = np.arange(self.ny + 1) * self.hy
        x, y = np.meshgrid(xs, ys, indexing="xy")
        x.flags.writeable = False
        y.flags.writeable = False
        return x, y

    @cached_property
    def weights(self) -> np.ndarray:
        """Trapezoid quadrature weights (area per node); they sum to width*height."""
        wx = np.full(self.nx + 1, self.hx)
        wy = np.full(self.ny + 1, self.hy)
        wx[[0, -1]] *= 0.5
        wy[[0, -1]] *= 0.5
        w = np.outer(wy, wx)
        w.flags.writeable = False
        return w

    def integrate(self, values: np.ndarray) -> float:
        """Trapezoid integral of a grid array over the rectangle."""
        return float(np.sum(self.weights * values))

    def contains(self, points: np.ndarray) -> np.ndarray:
        """Which points (k, 2) lie in the grid's rectangle (edges included)."""
        p = np.atleast_2d(np.asarray(points, dtype=float))
        return (p[:, 0] >= 0) & (p[:, 0] <= self.width) & (p[:, 1] >= 0) & (p[:, 1] <= self.height)

    def bilinear(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Cell indices (i, j) of each point and its 4 bilinear weights (k, 4) for nodes
        (i, j), (i+1, j), (i, j+1), (i+1, j+1). Points must lie in the rectangle."""
        p = np.atleast_2d(np.asarray(points, dtype=float))
        if p.ndim != 2 or p.shape[1] != 2:
            raise ConfigError("points.shape", p.shape, "must be (k, 2) positions (x, y)")
        bad = ~np.isfinite(p).all(axis=1) | ~self.contains(p)
        if bad.any():
            k = int(np.flatnonzero(bad)[0])
            raise ConfigError(
                f"points[{k}]",
                (float(p[k, 0]), float(p[k, 1])),
                f"outside the field [0, {self.width}] x [0, {self.height}]",
            )
        fx = p[:, 0] / self.hx
        fy = p[:, 1] / self.hy
        i = np.minimum(np.floor(fx).astype(int), self.nx - 1)
        j = np.minimum(np.floor(fy).astype(int), self.ny - 1)
        ax, ay = fx - i, fy - j
        w = np.stack([(1 - ax) * (1 - ay), ax * (1 - ay), (1 - ax) * ay, ax * ay], axis=1)
        return i, j, w

    def sample(self, values: np.ndarray, points: np.ndarray) -> np.ndarray:
        """Bilinear interpolation of a grid array at points (k, 2)."""
        i, j, w = self.bilinear(points)
        v = values
        return w[:, 0] * v[j, i] + w[:, 1] * v[j, i + 1] + w[:, 2] * v[j + 1, i] + w[:, 3] * v[j + 1, i + 1]
