"""The time-stepping schemes of FieldModel as small registered types, chosen by the orders:

* L1 (alpha < 1): implicit L1 for the Caputo derivative, its memory a registered History;
* Crank-Nicolson (alpha = 1, beta < 2): the Riesz operator with the averaged source;
* backward Euler (alpha = 1, beta = 2).

A scheme factors the solver once and builds each step's right-hand side; the model solves it.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, ClassVar, Protocol

import numpy as np

from .history import History, l1_a0

if TYPE_CHECKING:
    from .model import FieldModel


class Scheme(Protocol):
    """One implicit step (c0 - c1 L) u_new = rhs: `a0` weighs the newest difference (a sink may
    take at most a0 * rho per step); `history` is the L1 memory, or None."""

    name: ClassVar[str]
    a0: float
    history: History | None

    @staticmethod
    def applies(alpha: float, beta: float) -> bool: ...

    def rhs(self, m: FieldModel, u_old: np.ndarray, f_new: np.ndarray, sink: np.ndarray,
            sprays: bool) -> np.ndarray: ...


SCHEMES: list[type[Scheme]] = []  # in order of preference: the first that applies is used


def register_scheme(cls: type[Scheme]) -> type[Scheme]:
    SCHEMES.append(cls)
    return cls


def select_scheme(alpha: float, beta: float) -> type[Scheme]:
    return next(s for s in SCHEMES if s.applies(alpha, beta))


class _Implicit:
    """a0 (u_old - S_n) + f - s + boundary terms, with as few full-grid passes as possible
    (S_n = 0 without a history)."""

    history: History | None = None
    a0: float

    def rhs(self, m: FieldModel, u_old: np.ndarray, f_new: np.ndarray, sink: np.ndarray,
            sprays: bool) -> np.ndarray:
        inner = m._inner
        rhs = u_old - self.history.sum() if self.history is not None else u_old.copy()
        rhs *= self.a0
        rhs += f_new[inner]
        if sprays:
            rhs -= sink[inner]
        rhs += m._offset
        return rhs


@register_scheme
class L1Scheme(_Implicit):
    name = "L1"

    @staticmethod
    def applies(alpha: float, beta: float) -> bool:
        return alpha < 1.0

    def __init__(self, m: FieldModel, history: type[History], tolerance: float,
                 horizon: float) -> None:
        self.a0 = l1_a0(m.alpha, m.dt)
        m._solver.factor(self.a0, m.diffusivity)
        shape = m._u[m._inner].shape
        self.history = history(m.alpha, m.dt, shape, tolerance=tolerance, horizon=horizon)


@register_scheme
class CrankNicolson:
    name = "Crank-Nicolson"
    history = None

    @staticmethod
    def applies(alpha: float, beta: float) -> bool:
        return beta < 2.0

    def __init__(self, m: FieldModel, history: type[History], tolerance: float,
                 horizon: float) -> None:
        self.a0 = 1.0 / m.dt
        m._solver.factor(1.0, 0.5 * m.dt * m.diffusivity)

    def rhs(self, m: FieldModel, u_old: np.ndarray, f_new: np.ndarray, sink: np.ndarray,
            sprays: bool) -> np.ndarray:
        inner, dt, k = m._inner, m.dt, m.diffusivity
        f_old = m._f_prev if m._f_prev is not None else m.source_rate(m.t)
        lu = m._ax.apply(u_old, 1) + m._ay.apply(u_old, 0)
        return u_old + 0.5 * dt * k * lu + dt * (0.5 * (f_old + f_new)[inner] - sink[inner] + m._offset)


@register_scheme
class BackwardEuler(_Implicit):
    name = "backward Euler"

    @staticmethod
    def applies(alpha: float, beta: float) -> bool:
        return True

    def __init__(self, m: FieldModel, history: type[History], tolerance: float,
                 horizon: float) -> None:
        self.a0 = 1.0 / m.dt
        m._solver.factor(1.0 / m.dt, m.diffusivity)
