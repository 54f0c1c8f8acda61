"""Coverage: weighted Lloyd / CVT goals, clipped Voronoi cells, the paper's distributed-radius
variant and `Coverage`, the wrapper that carries the radius state across goal updates."""

from cropduster.coverage.centralized import (
    Coverage,
    CoverageError,
    DistributedResult,
    DistributedStep,
    LloydResult,
    RadiusState,
    cell_centroids,
    distributed_lloyd,
    distributed_update,
    lloyd,
    nearest,
    voronoi_cells,
    warm_up,
)

__all__ = ["Coverage", "CoverageError", "DistributedResult", "DistributedStep", "LloydResult",
           "RadiusState", "cell_centroids", "distributed_lloyd", "distributed_update", "lloyd",
           "nearest", "voronoi_cells", "warm_up"]
