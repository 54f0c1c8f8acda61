"""The field model against exact solutions: the paper's appendix figures and convergence orders."""

from __future__ import annotations

import numpy as np
import pytest

from cropduster.field import Dirichlet, FieldModel, Grid, Neumann, Robin
from tests.field_cases import (
    NEUMANN_FLUX,
    ROBIN_C1,
    ROBIN_C2,
    K,
    example1_exact,
    example1_source,
    example2_source,
    neumann_exact,
    neumann_source,
    observed_orders,
    robin_exact,
    robin_source,
    sine_exact,
    sine_source,
    smooth_exact,
    smooth_riesz_source,
)


def max_error(n, dt, t_end, exact, *, history="exact", **kw) -> float:
    g = Grid(n, n)
    m = FieldModel(g, diffusivity=K, dt=dt, initial=exact(g.x, g.y, 0.0), history=history, **kw)
    m.advance(t_end)
    assert abs(m.t - t_end) < dt / 2
    return float(np.abs(m.values - exact(g.x, g.y, m.t)).max())


# Max-abs errors of an independent L1 implementation at h = 1/20, tau = 1/250, t = 0.5.
@pytest.mark.parametrize(
    ("alpha", "reference"), [(0.6, 1.02e-5), (0.7, 1.95e-5), (0.8, 3.65e-5), (0.9, 6.68e-5)]
)
@pytest.mark.parametrize("history", ["exact", "fast"])
def test_appendix_example1_caputo(alpha, reference, history):
    err = max_error(
        20, 1 / 250, 0.5, example1_exact, alpha=alpha, source=example1_source(alpha), history=history
    )
    assert err <= 1.2 * reference


# Same grid, t = 1, the consistent source (k = 0.01, not the printed 0.02).
@pytest.mark.parametrize(
    ("beta", "reference"), [(1.3, 1.26e-5), (1.5, 1.21e-5), (1.7, 6.6e-6), (1.9, 4.3e-7)]
)
def test_appendix_example2_riesz(beta, reference):
    err = max_error(20, 1 / 250, 1.0, example1_exact, beta=beta, source=example2_source(beta))
    assert err <= 1.2 * reference


@pytest.mark.parametrize("alpha", [0.3, 0.5, 0.7, 0.9, 1.0])
def test_time_order_is_two_minus_alpha(alpha):
    # u = t^2 x(1-x) y(1-y): the 5-point stencil is exact on it, so only the time error remains
    taus = [1 / 20, 1 / 40, 1 / 80, 1 / 160]
    errs = [
        max_error(8, tau, 1.0, example1_exact, alpha=alpha, source=example1_source(alpha)) for tau in taus
    ]
    orders = observed_orders(taus, errs)
    assert np.all(np.abs(orders - (2 - alpha)) < 0.1), orders


@pytest.mark.parametrize("alpha", [0.7, 1.0])
def test_space_order_dirichlet_sine(alpha):
    # u = t sin(pi x) sin(pi y) is linear in t: L1 and backward Euler are exact in time
    ns = [8, 16, 32, 64]
    errs = [max_error(n, 0.05, 1.0, sine_exact, alpha=alpha, source=sine_source(alpha)) for n in ns]
    orders = observed_orders([1 / n for n in ns], errs)
    assert np.all(np.abs(orders - 2) < 0.1), orders


WALL_CASES = {
    "neumann": (Neumann(NEUMANN_FLUX), neumann_exact, neumann_source, [8, 16, 32, 64]),
    # the Robin error is not yet asymptotic on 8 cells (observed 1.72 from 8 to 16)
    "robin": (Robin(ROBIN_C1, ROBIN_C2), robin_exact, robin_source, [16, 32, 64, 128]),
}


@pytest.mark.parametrize("walls", sorted(WALL_CASES))
@pytest.mark.parametrize("alpha", [0.7, 1.0])
def test_space_order_neumann_and_robin(walls, alpha):
    boundary, exact, source, ns = WALL_CASES[walls]
    errs = [max_error(n, 0.05, 1.0, exact, alpha=alpha, boundary=boundary, source=source(alpha)) for n in ns]
    orders = observed_orders([1 / n for n in ns], errs)
    assert np.all(np.abs(orders - 2) < 0.15), orders


@pytest.mark.parametrize("beta", [1.3, 1.5, 1.7, 1.9])
def test_space_order_riesz_smooth(beta):
    ns = [16, 32, 64]
    errs = [max_error(n, 1 / 400, 0.5, smooth_exact, beta=beta, source=smooth_riesz_source(beta)) for n in ns]
    orders = observed_orders([1 / n for n in ns], errs)
    assert np.all(orders >= 1.5), orders


def test_time_space_fractional_both_orders():
    # alpha = 0.8 and beta = 1.7 at once: L1 with the Riesz operator; u = t^2 X^3 Y^3 needs the
    # Caputo derivative of t^2 = 2 t^(2-alpha) / Gamma(3 - alpha) in place of 2t.
    import math

    alpha, beta = 0.8, 1.7
    base = smooth_riesz_source(beta)

    def f(x, y, t):
        X, Y = (x * (1 - x)) ** 3, (y * (1 - y)) ** 3
        return base(x, y, t) - 2 * t * X * Y + 2 * t ** (2 - alpha) / math.gamma(3 - alpha) * X * Y

    taus = [1 / 10, 1 / 20, 1 / 40]
    errs = [max_error(64, tau, 1.0, smooth_exact, alpha=alpha, beta=beta, source=f) for tau in taus]
    orders = observed_orders(taus, errs)
    assert np.all(np.abs(orders - (2 - alpha)) < 0.1), orders


@pytest.mark.parametrize(
    "boundary", [Dirichlet(0.4), Neumann(0.3), Robin(0.5, -1.0)], ids=["dirichlet", "neumann", "robin"]
)
@pytest.mark.parametrize("alpha", [0.6, 1.0])
def test_spectral_solver_matches_sparse_lu(boundary, alpha, rng):
    g = Grid(17, 12, width=1.5, height=0.8)
    init = rng.random(g.shape)
    models = [
        FieldModel(g, diffusivity=0.02, dt=0.01, alpha=alpha, boundary=boundary, initial=init, solver=s)
        for s in ("spectral", "sparse")
    ]
    for m in models:
        m.advance(0.2)
    assert np.abs(models[0].values - models[1].values).max() < 1e-12 * np.abs(models[1].values).max() + 1e-13
