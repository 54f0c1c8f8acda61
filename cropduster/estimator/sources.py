"""Density sources: where the Controller's coverage and spray laws read the pest density (one
small protocol, `DensitySource`), and the mission's choice of source (`control.estimator`).

"readings" is the paper's, the latest raw reading of every sensor at its position; "model" (the
default for new missions) is cropduster.estimator.filter's estimate, updated every tick with the
readings and the sprays released since the last tick, and sampled at the grid nodes inside the
field. The paper missions keep "readings".
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Protocol

import numpy as np

from cropduster.config import Mission
from cropduster.errors import ConfigError
from cropduster.estimator.sampling import CoarseSampler
from cropduster.field import Spray
from cropduster.scenario import build_grid
from cropduster.sensors import Reading, ReadingBatch

__all__ = ["DensitySource", "ReadingsDensity", "EstimatorDensity", "make_density"]


class DensitySource(Protocol):
    """Where the coverage and the spray laws read the pest density."""

    def update(
        self, t_s: float, readings: Sequence[Reading] | ReadingBatch, sprays: Sequence[Spray] = ()
    ) -> None:
        """Take the readings (and the sprays released since the last update, model units)."""

    def density(self) -> tuple[np.ndarray, np.ndarray]:
        """(points (k, 2) in metres, density at them (k,), model units)."""

    def coverage_density(self) -> tuple[np.ndarray, np.ndarray]:
        """What the CVT weighs: (points (c, 2) in metres, weights (c,)); may be coarser than
        `density()` but keeps its total weight and first moment."""


class ReadingsDensity:
    """The paper's density: the latest reading of every sensor, at the position it reported."""

    def __init__(self) -> None:
        self._index: dict[int | str, int] = {}
        self._ids: tuple[int | str, ...] = ()
        self._pos = np.zeros((0, 2))
        self._val = np.zeros(0)

    def update(
        self, t_s: float, readings: Sequence[Reading] | ReadingBatch, sprays: Sequence[Spray] = ()
    ) -> None:
        """Keep the last reading and position given for each sensor (a batch of the same sensors is
        taken whole); the sprays do not change readings."""
        if not len(readings):
            return
        if isinstance(readings, ReadingBatch) and readings.sensors == self._ids:
            self._pos, self._val = readings.positions_m, readings.values  # the usual case
            return
        pos, val = self._pos.tolist(), self._val.tolist()
        for r in readings:
            k = self._index.get(r.sensor)
            if k is None:
                self._index[r.sensor] = len(pos)
                pos.append([r.x_m, r.y_m])
                val.append(r.value)
            else:
                pos[k], val[k] = [r.x_m, r.y_m], r.value
        self._ids = tuple(self._index)
        self._pos = np.array(pos, dtype=float).reshape(-1, 2)
        self._val = np.array(val, dtype=float)

    def density(self) -> tuple[np.ndarray, np.ndarray]:
        """The sensors' positions (metres) and latest readings."""
        return self._pos, self._val

    def coverage_density(self) -> tuple[np.ndarray, np.ndarray]:
        """The sensors themselves, as the paper."""
        return self._pos, self._val


class EstimatorDensity:
    """The fractional field model's estimate (cropduster.estimator.filter.Estimator, which never sees
    the mission's sources), sampled at the grid nodes inside the field polygon.

    The CVT weighs it on fewer points (`coverage_density`): the node values summed per cell of
    an adaptive quadtree (cropduster.estimator.sampling), split while a cell holds more than
    1 / (`cell_points` x vehicles.count) of the total, and never larger than 1/8 of the drones'
    spacing sqrt(field area / vehicles.count). So each drone's cell is resolved by ~64 points
    or more wherever it is, Lloyd's cost grows with the drones, not with the model grid, and
    the total weight and first moment are the dense nodes' exactly (tests/estimator/test_sampling.py)."""

    def __init__(self, mission: Mission, *, cell_points: int = 64) -> None:
        try:
            from cropduster.estimator.filter import Estimator
        except ImportError:
            raise ConfigError(
                "control.estimator", "model", "cropduster.estimator.filter is not installed in this build"
            ) from None
        self.estimator = Estimator(mission)
        grid = build_grid(mission)
        xy_model = np.column_stack([np.ravel(grid.x), np.ravel(grid.y)])
        xy = np.asarray(mission.field.to_metres(xy_model), dtype=float)
        self._inside = np.asarray(mission.field.contains_m(xy), dtype=bool)
        self._pts = xy[self._inside]
        cell = min(grid.hx, grid.hy)  # level 0: one node per cell
        n = max(1, int(mission.vehicles.count))
        spacing = math.sqrt(mission.field.polygon.area / n) / float(mission.field.scale_m)
        levels = max(0, int(math.floor(math.log2(spacing / 8.0 / cell))))
        self._coarse = CoarseSampler(
            xy_model[self._inside],
            cell,
            levels,
            origin=(-0.5 * cell, -0.5 * cell),
            max_fraction=1.0 / (cell_points * n),
        )
        self._to_m = mission.field.to_metres  # affine: centroids map to centroids

    def update(
        self, t_s: float, readings: Sequence[Reading] | ReadingBatch, sprays: Sequence[Spray] = ()
    ) -> None:
        """One estimator update with these readings and the sprays released since the last."""
        batch = readings if isinstance(readings, ReadingBatch) else list(readings)  # arrays kept
        self.estimator.update(t_s, batch, sprays=tuple(sprays))

    def density(self) -> tuple[np.ndarray, np.ndarray]:
        """The estimate at the grid nodes inside the field (metres, model density units)."""
        return self._pts, np.ravel(self.estimator.mean)[self._inside]

    def coverage_density(self) -> tuple[np.ndarray, np.ndarray]:
        """The estimate summed per quadtree cell, at the cells' weighted centroids (metres)."""
        pts, w = self._coarse.sample(np.ravel(self.estimator.mean)[self._inside])
        return np.asarray(self._to_m(pts), dtype=float).reshape(-1, 2), w


def make_density(mission: Mission) -> DensitySource:
    """The mission's density source (`control.estimator`)."""
    if mission.control.estimator == "readings":
        return ReadingsDensity()
    return EstimatorDensity(mission)
