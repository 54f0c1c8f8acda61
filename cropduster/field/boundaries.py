"""Boundary conditions of the field, the same on all four walls.

Dirichlet fixes the density; Neumann fixes the outward normal derivative; Robin is the paper's
general form d(rho)/dn = c1 + c2*rho (c2 <= 0 is physical: c2 > 0 feeds pest in at the wall).
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass

from cropduster.validate import real as _finite


@dataclass(frozen=True)
class Dirichlet:
    """rho = value on the walls."""

    value: float = 0.0

    def __post_init__(self) -> None:
        _finite("Dirichlet.value", self.value)


@dataclass(frozen=True)
class Robin:
    """d(rho)/dn = c1 + c2*rho on the walls, n the outward normal."""

    c1: float = 0.0
    c2: float = 0.0

    def __post_init__(self) -> None:
        _finite("Robin.c1", self.c1)
        _finite("Robin.c2", self.c2)
        if self.c2 > 0:
            warnings.warn(f"Robin.c2 = {self.c2!r} > 0 feeds pest in at the wall", stacklevel=3)


@dataclass(frozen=True)
class Neumann:
    """d(rho)/dn = flux on the walls, n the outward normal (flux 0: no pest crosses the wall)."""

    flux: float = 0.0

    def __post_init__(self) -> None:
        _finite("Neumann.flux", self.flux)

    @property
    def c1(self) -> float:
        """The Robin form's c1: the flux."""
        return float(self.flux)

    @property
    def c2(self) -> float:
        """The Robin form's c2: 0 for Neumann."""
        return 0.0


Boundary = Dirichlet | Neumann | Robin
