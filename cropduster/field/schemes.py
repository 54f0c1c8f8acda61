"""The time-stepping schemes of FieldModel as small registered types, chosen by the orders:

* L1 (alpha < 1): implicit L1 for the Caputo derivative, its memory a registered History;
* Crank-Nicolson (alpha = 1, beta < 2): the Riesz operator with the averaged source;
* backward Euler (alpha = 1, beta = 2).

A scheme factors the solver once and builds each step's right-hand side; the model solves it.
Schemes read the model through `SchemeModel`, so this module does not import the model.
"""

from __future__ import annotations

from typing import ClassVar, Protocol

import numpy as np

from .history import History, l1_a0


class AxisOperator(Protocol):
    """A 1-D operator of one grid axis (a Laplacian or a Riesz axis), applied along `axis`."""

    def apply(self, a: np.ndarray, axis: int) -> np.ndarray:
        """a with the operator applied along `axis`."""


class FactoredSolver(Protocol):
    """The solver of (c0 - c1 L) u = rhs, factored once for the scheme's c0 and c1."""

    def factor(self, c0: float, c1: float) -> None:
        """Prepare solves of (c0 - c1 L) u = rhs."""


class SchemeModel(Protocol):
    """What a scheme reads of the model it steps (FieldModel is one): its orders, step and
    diffusivity, the time and density, the unknowns' slice of the grid, the axis operators and
    their solver, the boundary offset, and the source rate of the last step."""

    @property
    def alpha(self) -> float:
        """The Caputo order."""

    @property
    def dt(self) -> float:
        """The time step."""

    @property
    def diffusivity(self) -> float:
        """The diffusivity k."""

    @property
    def t(self) -> float:
        """The model time reached."""

    @property
    def inner(self) -> tuple[slice, slice]:
        """The unknowns' slice of the grid (the walls excluded for Dirichlet)."""

    @property
    def ax(self) -> AxisOperator:
        """The x axis operator."""

    @property
    def ay(self) -> AxisOperator:
        """The y axis operator."""

    @property
    def solver(self) -> FactoredSolver:
        """The solver of the implicit step, factored by the scheme."""

    @property
    def offset(self) -> np.ndarray:
        """The boundary terms of the operator (diffusivity included), on the unknowns."""

    @property
    def last_source(self) -> np.ndarray | None:
        """The source rate of the last step (None before the first)."""

    @property
    def values(self) -> np.ndarray:
        """The density on the grid (read-only)."""

    def source_rate(self, t: float) -> np.ndarray:
        """The sources' rate on the grid at time t."""


class Scheme(Protocol):
    """One implicit step (c0 - c1 L) u_new = rhs: `a0` weighs the newest difference (a sink may
    take at most a0 * rho per step); `history` is the L1 memory, or None."""

    name: ClassVar[str]
    a0: float
    history: History | None

    def __init__(self, m: SchemeModel, history: type[History], tolerance: float, horizon: float) -> None:
        """Factor the model's solver for this scheme (and size its memory, if it has one)."""

    @staticmethod
    def applies(alpha: float, beta: float) -> bool:
        """Whether this scheme steps the model of these orders."""

    def rhs(
        self, m: SchemeModel, u_old: np.ndarray, f_new: np.ndarray, sink: np.ndarray, sprays: bool
    ) -> np.ndarray:
        """The right-hand side of this step's implicit solve, on the unknowns."""


SCHEMES: list[type[Scheme]] = []  # in order of preference: the first that applies is used


def register_scheme(cls: type[Scheme]) -> type[Scheme]:
    """Class decorator: add a scheme to SCHEMES, after those registered before it."""
    SCHEMES.append(cls)
    return cls


def select_scheme(alpha: float, beta: float) -> type[Scheme]:
    """The first registered scheme that applies to these orders."""
    return next(s for s in SCHEMES if s.applies(alpha, beta))


class _Implicit:
    """a0 (u_old - S_n) + f - s + boundary terms, with as few full-grid passes as possible
    (S_n = 0 without a history)."""

    history: History | None = None
    a0: float
    offset_nonzero: bool | None = None  # found at the first step: the boundary offset is constant
    scratch: np.ndarray | None = None  # the right-hand side's buffer, kept: a fresh grid-sized
    # array each step costs its page faults (0.8 ms of a 513^2 step, measured); the solve may
    # overwrite it, and nothing holds it past the step

    def rhs(
        self, m: SchemeModel, u_old: np.ndarray, f_new: np.ndarray, sink: np.ndarray, sprays: bool
    ) -> np.ndarray:
        """a0 (u_old - S_n) + f_new - sink + the boundary offset, on the unknowns."""
        inner = m.inner
        if self.scratch is None or self.scratch.shape != u_old.shape:
            self.scratch = np.empty(u_old.shape)
        rhs = self.scratch
        if self.history is not None:
            np.subtract(u_old, self.history.sum(), out=rhs)
        else:
            np.copyto(rhs, u_old)
        rhs *= self.a0
        rhs += f_new[inner]
        if sprays:
            rhs -= sink[inner]
        if self.offset_nonzero is None:  # homogeneous walls add nothing (x + 0.0 is x)
            self.offset_nonzero = bool(np.any(m.offset))
        if self.offset_nonzero:
            rhs += m.offset
        return rhs


@register_scheme
class L1Scheme(_Implicit):
    """Implicit L1 for the Caputo derivative (alpha < 1), its memory a History."""

    name: ClassVar[str] = "L1"

    @staticmethod
    def applies(alpha: float, beta: float) -> bool:
        """alpha < 1: the Caputo derivative needs its memory."""
        return alpha < 1.0

    def __init__(self, m: SchemeModel, history: type[History], tolerance: float, horizon: float) -> None:
        self.a0 = l1_a0(m.alpha, m.dt)
        m.solver.factor(self.a0, m.diffusivity)
        shape = m.values[m.inner].shape
        self.history = history(m.alpha, m.dt, shape, tolerance=tolerance, horizon=horizon)


@register_scheme
class CrankNicolson:
    """Crank-Nicolson for alpha = 1 with the Riesz operator (beta < 2), source averaged."""

    name: ClassVar[str] = "Crank-Nicolson"
    history: History | None = None

    @staticmethod
    def applies(alpha: float, beta: float) -> bool:
        """alpha = 1 with a Riesz operator (beta < 2)."""
        return beta < 2.0

    def __init__(self, m: SchemeModel, history: type[History], tolerance: float, horizon: float) -> None:
        self.a0 = 1.0 / m.dt
        m.solver.factor(1.0, 0.5 * m.dt * m.diffusivity)

    def rhs(
        self, m: SchemeModel, u_old: np.ndarray, f_new: np.ndarray, sink: np.ndarray, sprays: bool
    ) -> np.ndarray:
        """u_old + dt/2 k L u_old + dt (mean of the old and new source - sink + offset)."""
        inner, dt, k = m.inner, m.dt, m.diffusivity
        f_old = m.last_source if m.last_source is not None else m.source_rate(m.t)
        lu = m.ax.apply(u_old, 1) + m.ay.apply(u_old, 0)
        return u_old + 0.5 * dt * k * lu + dt * (0.5 * (f_old + f_new)[inner] - sink[inner] + m.offset)


@register_scheme
class BackwardEuler(_Implicit):
    """Backward Euler for alpha = 1, beta = 2 (the classical Laplacian)."""

    name: ClassVar[str] = "backward Euler"

    @staticmethod
    def applies(alpha: float, beta: float) -> bool:
        """The fallback: alpha = 1, beta = 2."""
        return True

    def __init__(self, m: SchemeModel, history: type[History], tolerance: float, horizon: float) -> None:
        self.a0 = 1.0 / m.dt
        m.solver.factor(1.0 / m.dt, m.diffusivity)
