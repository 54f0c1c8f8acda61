"""The paper's distributed coverage: each drone reads only the sensors and drones within its
radius R_i, doubling R_i until R_i > 2 d_i (`distributed_update`), and Lloyd's iteration over
such updates with the radius state carried (`distributed_lloyd`)."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.spatial import ConvexHull, QhullError
from shapely.geometry import Polygon

from cropduster.coverage.cells import clipped_cells, keep_all_inside, region_edges
from cropduster.coverage.centralized import LloydResult, iterate
from cropduster.coverage.inputs import CoverageError, checked_problem, column_bounds
from cropduster.coverage.kernels import local_cell

__all__ = [
    "radius_defaults",
    "RadiusState",
    "DistributedStep",
    "distributed_update",
    "hull_of",
    "distributed_update_checked",
    "DistributedResult",
    "distributed_lloyd",
]


def radius_defaults(initial_radius: float | None, delta_r: float | None, size: float) -> tuple[float, float]:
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
        """Every one of n drones at R_0 = initial_radius, none unchanged yet."""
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


def _hull(pts: np.ndarray) -> np.ndarray:
    """Convex hull vertices of the points (a padded box when they are degenerate)."""
    if len(pts) >= 3:
        try:
            h = ConvexHull(pts)
            return pts[h.vertices]
        except QhullError:
            pass
    lo, hi = column_bounds(pts)
    lo, hi = lo - 1e-9, hi + 1e-9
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
    d_i as `rule` says (see local_cell: "exact", the default, guarantees the centralized goal;
    "paper" uses the farthest sensor of the cell, as printed). After `patience` (3) updates in a
    row without doubling, R_i is decreased by delta_r (not below initial_radius) for the next
    update."""
    pts, w, g, reg, size = checked_problem(points, weights, generators, region)
    initial_radius, delta_r = radius_defaults(initial_radius, delta_r, size)
    return distributed_update_checked(
        pts, w, g, state, reg, size, hull_of(pts), initial_radius, delta_r, patience, rule
    )


def hull_of(pts: np.ndarray) -> np.ndarray:
    """The points' convex hull vertices, or an empty (0, 2) array for no points."""
    return _hull(pts) if len(pts) else np.zeros((0, 2))


def distributed_update_checked(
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
    region_edges) given: Lloyd's loop computes them once, the points do not move."""
    n = len(g)
    if not (np.isfinite(delta_r) and delta_r > 0):
        raise CoverageError(f"delta_r = {delta_r!r}: must be > 0")
    st = state if state is not None else RadiusState.initial(n, initial_radius)
    if len(st.radius) != n:
        raise CoverageError(f"state: has {len(st.radius)} radii for {n} generators")
    if rule not in ("exact", "paper"):
        raise CoverageError(f"rule = {rule!r}: must be 'exact' or 'paper'")
    everything = np.vstack([pts, g])
    lo, hi = column_bounds(everything)
    reach = float(np.hypot(*(hi - lo)))  # a radius that sees every sensor/drone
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
            seen, mine, d_i, mass, sx, sy = local_cell(i, pts, w, g, r, hull, exact)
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
    goals[heavy] = keep_all_inside(centroids[heavy], reg, size, edges)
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
    pts, w, g, reg, size = checked_problem(points, weights, generators, region)
    initial_radius, delta_r = radius_defaults(initial_radius, delta_r, size)
    steps: list[DistributedStep] = []
    hull = hull_of(pts)
    edges = region_edges(reg)

    def update(g: np.ndarray, _assignment: np.ndarray) -> np.ndarray:
        """One distributed update from g, its state carried from the previous update."""
        step = distributed_update_checked(
            pts,
            w,
            g,
            steps[-1].state if steps else state,
            reg,
            size,
            hull,
            initial_radius,
            delta_r,
            patience,
            rule,
            edges,
        )
        steps.append(step)
        return step.goals

    g, assignment, e, iterations, converged = iterate(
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
    polys = clipped_cells(g, pts, reg) if cells else ()
    return DistributedResult(g, iterations, e, assignment, polys, converged, read, st, tuple(steps))
