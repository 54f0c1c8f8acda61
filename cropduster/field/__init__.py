"""The fractional field model of the pest density (model units; see FieldModel)."""

from .boundaries import Dirichlet, Neumann, Robin
from .grid import Grid
from .model import MAX_DENSITY, FieldModel, estimate_nbytes
from .soe import SumOfExponentials, power_kernel_soe
from .sources import PointSource, Spray

__all__ = [
    "Dirichlet",
    "FieldModel",
    "MAX_DENSITY",
    "Grid",
    "Neumann",
    "PointSource",
    "Robin",
    "Spray",
    "estimate_nbytes",
    "SumOfExponentials",
    "power_kernel_soe",
]
