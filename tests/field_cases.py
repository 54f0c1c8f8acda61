"""Manufactured and paper-appendix solutions for the field-model tests (exact u and its source)."""

from __future__ import annotations

import math

import numpy as np
from scipy.optimize import brentq
from scipy.special import gamma

K = 0.01  # the appendix's diffusivity


def caputo_of_t(alpha: float, t: float) -> float:
    """Caputo derivative of order alpha of u(t) = t."""
    return 1.0 if alpha == 1.0 else t ** (1.0 - alpha) / math.gamma(2.0 - alpha)


def example1_source(alpha: float):
    """Appendix Example 1: u = t^2 X Y, X = x - x^2, Dirichlet 0, k = 0.01."""

    def f(x, y, t):
        X, Y = x - x * x, y - y * y
        return 2 * t ** (2 - alpha) / math.gamma(3 - alpha) * X * Y + 2 * K * t * t * (X + Y)

    return f


def example1_exact(x, y, t):
    return t * t * (x - x * x) * (y - y * y)


def _riesz_sum(x, beta):
    """S(x) = D_left + D_right of X = x - x^2 extended by zero (Riemann-Liouville of order beta)."""
    with np.errstate(divide="ignore", invalid="ignore"):
        s = (x ** (1 - beta) + (1 - x) ** (1 - beta)) / gamma(2 - beta) - 2 * (
            x ** (2 - beta) + (1 - x) ** (2 - beta)
        ) / gamma(3 - beta)
    return np.where(np.isfinite(s), s, 0.0)  # only boundary nodes (known values) are singular


def example2_source(beta: float):
    """Appendix Example 2 with the consistent coefficient k = 0.01 (the paper prints 0.02)."""
    cb = 1.0 / (2.0 * math.cos(beta * math.pi / 2.0))

    def f(x, y, t):
        X, Y = x - x * x, y - y * y
        return 2 * t * X * Y + K * cb * t * t * (Y * _riesz_sum(x, beta) + X * _riesz_sum(y, beta))

    return f


def sine_source(alpha: float):
    """u = t sin(pi x) sin(pi y), Dirichlet 0: linear in t, so L1/backward Euler are exact in time."""

    def f(x, y, t):
        s = np.sin(np.pi * x) * np.sin(np.pi * y)
        return (caputo_of_t(alpha, t) + 2 * K * np.pi**2 * t) * s

    return f


def sine_exact(x, y, t):
    return t * np.sin(np.pi * x) * np.sin(np.pi * y)


NEUMANN_FLUX = 0.3


def neumann_exact(x, y, t):
    """dU/dn = NEUMANN_FLUX on every wall: t(cos pi x + cos pi y) + F((x-1/2)^2 + (y-1/2)^2)."""
    return t * (np.cos(np.pi * x) + np.cos(np.pi * y)) + NEUMANN_FLUX * ((x - 0.5) ** 2 + (y - 0.5) ** 2)


def neumann_source(alpha: float):
    def f(x, y, t):
        c = np.cos(np.pi * x) + np.cos(np.pi * y)
        return caputo_of_t(alpha, t) * c + K * np.pi**2 * t * c - 4 * K * NEUMANN_FLUX

    return f


ROBIN_C1, ROBIN_C2 = 0.5, -1.0
# a(x) = cos(w (x - 1/2)) satisfies da/dn = c2 a on both ends when -w tan(w/2) = c2
ROBIN_W = brentq(lambda w: w * math.tan(w / 2) + ROBIN_C2, 1e-6, math.pi - 1e-6)
ROBIN_K0 = -ROBIN_C1 / ROBIN_C2  # the constant that satisfies dK/dn = c1 + c2 K


def robin_exact(x, y, t):
    a = np.cos(ROBIN_W * (x - 0.5)) * np.cos(ROBIN_W * (y - 0.5))
    return t * a + ROBIN_K0


def robin_source(alpha: float):
    def f(x, y, t):
        a = np.cos(ROBIN_W * (x - 0.5)) * np.cos(ROBIN_W * (y - 0.5))
        return (caputo_of_t(alpha, t) + 2 * K * ROBIN_W**2 * t) * a

    return f


def _rl_poly(c: list[float], z, beta):
    """Left Riemann-Liouville derivative of sum_m c[m] z^m (from z = 0)."""
    out = 0.0
    for m, cm in enumerate(c):
        if cm:
            out = out + cm * gamma(m + 1) / gamma(m + 1 - beta) * z ** (m - beta)
    return out


# z^3 (1 - z)^3 = z^3 - 3 z^4 + 3 z^5 - z^6, symmetric under z -> 1 - z; its zero extension is
# C^2 across the walls. (z^2 (1 - z)^2, only C^1, shows order ~1 at h = 1/16..1/64 for beta <= 1.7.)
SMOOTH_POLY = [0.0, 0.0, 0.0, 1.0, -3.0, 3.0, -1.0]


def smooth_exact(x, y, t):
    return t * t * (x * (1 - x)) ** 3 * (y * (1 - y)) ** 3


def smooth_riesz_source(beta: float):
    """u = t^2 x^3(1-x)^3 y^3(1-y)^3 extended by zero under Riesz diffusion."""
    cb = 1.0 / (2.0 * math.cos(beta * math.pi / 2.0))

    def riesz(z):
        with np.errstate(divide="ignore", invalid="ignore"):
            r = -cb * (_rl_poly(SMOOTH_POLY, z, beta) + _rl_poly(SMOOTH_POLY, 1 - z, beta))
        return np.where(np.isfinite(r), r, 0.0)

    def f(x, y, t):
        X, Y = (x * (1 - x)) ** 3, (y * (1 - y)) ** 3
        return 2 * t * X * Y - K * t * t * (Y * riesz(x) + X * riesz(y))

    return f


def observed_orders(hs, errors) -> np.ndarray:
    hs, errors = np.asarray(hs, float), np.asarray(errors, float)
    return np.log(errors[:-1] / errors[1:]) / np.log(hs[:-1] / hs[1:])
