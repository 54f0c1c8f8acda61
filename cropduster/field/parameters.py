"""The field model's parameters and their rules, checked here once: FieldModel calls
check_parameters with its argument names, a mission's [model] table with prefix "model.", so an
error names the key path where it is raised ("alpha = 1.5" or "model.alpha = 1.5")."""

from __future__ import annotations

from typing import Any

from cropduster.errors import ConfigError
from cropduster.validate import choice, in_range, positive

from .boundaries import Boundary, Dirichlet, Neumann, Robin
from .history import HISTORIES
from .operators import SOLVERS
from .soe import check_tolerance

SOLVER_CHOICES = ("auto", *SOLVERS)  # "auto": the spectral solver


def check_boundary(boundary: Any, beta: float, *, key: str = "boundary") -> Boundary:
    """A Dirichlet, Neumann or Robin boundary that the space operator of order beta supports."""
    if not isinstance(boundary, Dirichlet | Neumann | Robin):
        raise ConfigError(key, boundary, "must be Dirichlet, Neumann or Robin")
    if beta < 2.0 and not (isinstance(boundary, Dirichlet) and boundary.value == 0.0):
        raise ConfigError(
            key,
            boundary,
            f"the Riesz operator (beta = {beta!r} < 2) is defined with "
            "zero density outside the field: only Dirichlet(0.0) (kind = 'dirichlet', "
            "value = 0) is supported",
        )
    return boundary


def check_parameters(
    *,
    diffusivity: Any,
    dt: Any,
    alpha: Any = 1.0,
    beta: Any = 2.0,
    boundary: Any = None,
    history: Any = "fast",
    tolerance: Any = 1e-9,
    solver: Any = "auto",
    prefix: str = "",
) -> dict[str, Any]:
    """The checked parameters (numbers as floats); ConfigError naming prefix + the parameter.
    `boundary` None skips the boundary (a caller that checks it itself)."""
    out: dict[str, Any] = {
        "diffusivity": positive(f"{prefix}diffusivity", diffusivity),
        "dt": positive(f"{prefix}dt", dt),
        "alpha": in_range(f"{prefix}alpha", alpha, 0.0, 1.0, what="the Caputo order"),
        "beta": in_range(f"{prefix}beta", beta, 1.0, 2.0, what="the Riesz order"),
        "history": choice(f"{prefix}history", history, tuple(HISTORIES)),
        "tolerance": check_tolerance(tolerance, f"{prefix}tolerance"),
        "solver": choice(f"{prefix}solver", solver, SOLVER_CHOICES),
    }
    if boundary is not None:
        out["boundary"] = check_boundary(boundary, float(out["beta"]), key=f"{prefix}boundary")
    return out
