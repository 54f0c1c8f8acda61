"""Point sources (pest deposits) and sprays (sinks), conserved on any mesh.

A deposit of rate r at a point is spread over the four nodes of its cell with bilinear weights,
each divided by that node's trapezoid area, so the grid integral of the added density rate is
exactly r wherever the point sits (the original platform wrote it into one node, so its strength
depended on the mesh). A spray spreads its rate uniformly over the nodes of its disc footprint,
normalised the same way.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from cropduster.errors import ConfigError
from cropduster.validate import nonneg

from .grid import Grid

Position = tuple[float, float] | Callable[[float], tuple[float, float]]
Rate = float | Callable[[float], float]


def _value(rate: Rate, t: float, name: str) -> float:
    """A rate (a number or f(t)) at t, finite or ConfigError naming it."""
    v = float(rate(t)) if callable(rate) else float(rate)
    if not math.isfinite(v):  # evaluated every step: the plain test, not validate.real
        raise ConfigError(name, v, f"must be finite (at t = {t!r})")
    return v


def _position(position: Position, t: float, name: str) -> tuple[float, float]:
    """A position (a point or f(t)) at t, finite or ConfigError naming it."""
    p = position(t) if callable(position) else position
    x, y = (float(c) for c in p)
    if not (math.isfinite(x) and math.isfinite(y)):
        raise ConfigError(name, (x, y), f"must be finite (at t = {t!r})")
    return x, y


def point_deposit(grid: Grid, position: tuple[float, float], rate: float) -> np.ndarray:
    """Density rate whose trapezoid integral is exactly `rate`, spread bilinearly over a cell."""
    out = np.zeros(grid.shape)
    rows, cols, w = _bilinear_cell(grid, position)
    out[rows, cols] = rate * w / grid.weights[rows, cols]
    return out


def _bilinear_cell(grid: Grid, position: tuple[float, float]) -> tuple[slice, slice, np.ndarray]:
    """The cell holding `position` (rows, cols: 2 x 2 nodes) and its bilinear weights there:
    Grid.bilinear's figures for one point, in scalar arithmetic (it runs every step)."""
    x, y = float(position[0]), float(position[1])
    if not (math.isfinite(x) and math.isfinite(y) and 0 <= x <= grid.width and 0 <= y <= grid.height):
        grid.bilinear(np.array([position]))  # raises the ConfigError that names the point
    fx, fy = x / grid.hx, y / grid.hy
    i, j = min(math.floor(fx), grid.nx - 1), min(math.floor(fy), grid.ny - 1)
    ax, ay = fx - i, fy - j
    w = np.array([[(1 - ax) * (1 - ay), ax * (1 - ay)], [(1 - ax) * ay, ax * ay]])
    return slice(j, j + 2), slice(i, i + 2), w


@dataclass(frozen=True)
class PointSource:
    """A pest source: position (x, y) or t -> (x, y); rate (amount per unit time) or t -> rate."""

    position: Position
    rate: Rate

    def __call__(self, grid: Grid, t: float) -> np.ndarray:
        return point_deposit(
            grid,
            _position(self.position, t, "PointSource.position"),
            _value(self.rate, t, "PointSource.rate"),
        )

    def patch(self, grid: Grid, t: float) -> tuple[slice, slice, np.ndarray]:
        """The deposit at t where it is not zero: (rows, cols, values), self(grid, t)[rows, cols]."""
        position = _position(self.position, t, "PointSource.position")
        rate = _value(self.rate, t, "PointSource.rate")
        rows, cols, w = _bilinear_cell(grid, position)
        return rows, cols, rate * w / grid.weights[rows, cols]


@dataclass(frozen=True)
class Spray:
    """A drone's spray: removes `rate` (amount per unit time) over a disc of `radius` at `position`."""

    position: tuple[float, float]
    rate: float
    radius: float = 0.0

    def __post_init__(self) -> None:
        x, y = (float(c) for c in self.position)
        r, rad = self.rate, self.radius
        if type(r) is float and type(rad) is float and 0.0 <= r < math.inf and 0.0 <= rad < math.inf:
            if math.isfinite(x) and math.isfinite(y):
                return  # the common case, one per spraying drone per step: no further checks
        if not (math.isfinite(x) and math.isfinite(y)):
            raise ConfigError("Spray.position", self.position, "must be finite")
        nonneg("Spray.rate", self.rate)
        nonneg("Spray.radius", self.radius)

    def footprint(self, grid: Grid) -> np.ndarray:
        """Density rate per unit spray rate (grid integral exactly 1): uniform over the nodes in
        the disc; bilinear at the centre when the disc holds no node."""
        rows, cols, values = self.patch(grid)
        out = np.zeros(grid.shape)
        out[rows, cols] = values
        return out

    def patch(self, grid: Grid) -> tuple[slice, slice, np.ndarray]:
        """The footprint where it is not zero: (rows, cols, values) with footprint[rows, cols] =
        values and zero elsewhere. The disc's nodes are found in its bounding box only, which
        holds the same nodes in the same order as the whole grid (so the same mass)."""
        x, y = float(self.position[0]), float(self.position[1])
        if self.radius > 0:
            r = self.radius
            i0 = max(int(math.floor((x - r) / grid.hx)) - 1, 0)
            i1 = min(int(math.ceil((x + r) / grid.hx)) + 2, grid.nx + 1)
            j0 = max(int(math.floor((y - r) / grid.hy)) - 1, 0)
            j1 = min(int(math.ceil((y + r) / grid.hy)) + 2, grid.ny + 1)
            if i0 < i1 and j0 < j1:
                rows, cols = slice(j0, j1), slice(i0, i1)
                mask = (grid.x[rows, cols] - x) ** 2 + (grid.y[rows, cols] - y) ** 2 <= r**2
                mass = float(np.sum(grid.weights[rows, cols][mask]))
                if mass > 0:
                    return rows, cols, np.where(mask, 1.0 / mass, 0.0)
        rows, cols, w = _bilinear_cell(grid, (x, y))
        return rows, cols, w / grid.weights[rows, cols]
