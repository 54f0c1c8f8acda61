"""The fractional field model of the pest density (model units; see FieldModel)."""

from .boundaries import Dirichlet, Neumann, Robin
from .grid import Grid
from .model import FieldModel
from .soe import SumOfExponentials, power_kernel_soe
from .sources import PointSource, Spray

__all__ = [
    "Dirichlet",
    "FieldModel",
    "Grid",
    "Neumann",
    "PointSource",
    "Robin",
    "Spray",
    "SumOfExponentials",
    "power_kernel_soe",
]
