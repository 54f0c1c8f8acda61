"""`Coverage`: the controller's CVT goals update after update, centralized or distributed with
each drone's radius state carried across updates; and `warm_up`, which loads the compiled
kernels before a service's clock starts."""

from __future__ import annotations

import numpy as np
from shapely.geometry import Polygon

from cropduster.coverage.cells import region_edges
from cropduster.coverage.centralized import LloydResult, lloyd
from cropduster.coverage.distributed import (
    RadiusState,
    distributed_lloyd,
    distributed_update_checked,
    hull_of,
    radius_defaults,
)
from cropduster.coverage.inputs import CoverageError, check_region, check_xy, problem_size

__all__ = ["Coverage", "warm_up"]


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
        self.region = check_region(region)
        self.initial_radius = initial_radius
        self.delta_r = delta_r
        self.patience = int(patience)
        self.rule = rule
        self.max_iter = max_iter
        self.tol = tol
        self.count = int(count)
        self.state: RadiusState | None = None  # every drone's, once the first update ran
        self.last: LloydResult | None = None  # the last update's result (a DistributedResult)

    def goals(
        self, points: object, weights: object, positions: object, members: object | None = None
    ) -> tuple[np.ndarray, np.ndarray]:
        """Goals of the member drones (k, 2: all `count` when `members` is None) from their
        positions, and the sensors each drone read for them (count,: 0 for the others; the
        centralized variant counts every point once per Lloyd iteration for every member)."""
        pos = np.asarray(positions, dtype=float).reshape(-1, 2)  # members are checked below
        if len(pos) != self.count:
            raise CoverageError(f"positions: {len(pos)} drones, the coverage has {self.count}")
        idx = np.arange(self.count) if members is None else np.flatnonzero(np.asarray(members, dtype=bool))
        read = np.zeros(self.count, dtype=int)
        if not self.distributed:
            res = lloyd(
                points,
                weights,
                pos[idx],
                region=self.region,
                tol=self.tol,
                max_iter=self.max_iter,
                cells=False,
            )
            self.last = res
            read[idx] = len(res.assignment) * max(res.iterations, 1)
            return np.array(res.generators, dtype=float), read
        st = None if self.state is None else RadiusState(self.state.radius[idx], self.state.unchanged[idx])
        res = distributed_lloyd(
            points,
            weights,
            pos[idx],
            initial_radius=self.initial_radius,
            delta_r=self.delta_r,
            region=self.region,
            state=st,
            tol=self.tol,
            max_iter=self.max_iter,
            patience=self.patience,
            rule=self.rule,
            cells=False,
        )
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
        """The R_0 distributed_lloyd starts from for these generators (see radius_defaults)."""
        pts = check_xy("points", points)
        return radius_defaults(self.initial_radius, self.delta_r, problem_size(pts, generators, self.region))[
            0
        ]


def warm_up() -> None:
    """Load the compiled kernels now (numba compiles them on first call, or loads them from its
    disk cache: 0.1-1 s), so that a service pays it before its clock starts, not at the first
    goal update in flight. The tiny problems take the real calls' argument types."""
    region = Polygon([(0, 0), (1, 0), (1, 1), (0, 1)])
    pts, w = np.array([[0.1, 0.1], [0.9, 0.9], [0.5, 0.2], [0.2, 0.7]]), np.ones(4)
    lloyd(pts, w, [[0.2, 0.2], [0.8, 0.8]], region=region, cells=False, max_iter=2)
    lloyd(pts, w, [[0.2, 0.2], [0.8, 0.8]], cells=False, max_iter=2)
    g = np.array([[0.2, 0.2], [0.8, 0.8]])
    distributed_update_checked(
        pts, w, g, None, region, 1.5, hull_of(pts), 0.1, 0.05, 3, "exact", region_edges(region)
    )
