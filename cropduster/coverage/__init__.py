"""Coverage: density-weighted Centroidal Voronoi Tessellations over sensor readings (the paper's §3).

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

Modules: inputs (checked inputs, the problem size), kernels (the numba-compiled loops), cells
(nearest generators, centroids kept in the region, clipped Voronoi cells), centralized (`lloyd`),
distributed (the radius variant), goals (`Coverage`, `warm_up`).
"""

from cropduster.coverage.cells import nearest, voronoi_cells
from cropduster.coverage.centralized import LloydResult, cell_centroids, lloyd
from cropduster.coverage.distributed import (
    DistributedResult,
    DistributedStep,
    RadiusState,
    distributed_lloyd,
    distributed_update,
)
from cropduster.coverage.goals import Coverage, warm_up
from cropduster.coverage.inputs import CoverageError

__all__ = [
    "Coverage",
    "CoverageError",
    "DistributedResult",
    "DistributedStep",
    "LloydResult",
    "RadiusState",
    "cell_centroids",
    "distributed_lloyd",
    "distributed_update",
    "lloyd",
    "nearest",
    "voronoi_cells",
    "warm_up",
]
