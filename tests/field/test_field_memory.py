"""Fractional memory: the SOE kernel, fast vs exact history, and the Riemann-Liouville check."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.integrate import quad

from cropduster.field import FieldModel, Grid, Neumann, PointSource, power_kernel_soe


@pytest.mark.parametrize("alpha", [0.1, 0.5, 0.7, 0.95])
@pytest.mark.parametrize("tol", [1e-6, 1e-9, 1e-12])
def test_soe_relative_error_on_fresh_points(alpha, tol, rng):
    soe = power_kernel_soe(alpha, 0.002, 6.0, tol)
    t = np.exp(rng.uniform(np.log(0.002), np.log(6.0), 20_000))
    rel = np.abs(soe(t) * t**alpha - 1.0)
    assert rel.max() <= tol
    assert np.all(soe.weights > 0) and np.all(soe.exponents > 0)


def test_soe_size_grows_only_logarithmically_with_horizon():
    sizes = [len(power_kernel_soe(0.7, 0.002, 0.002 * 10**k, 1e-9)) for k in (3, 4, 5, 6)]
    assert all(b > a for a, b in zip(sizes, sizes[1:], strict=False))
    assert max(np.diff(sizes)) <= 8  # a few nodes per decade, not a factor
    assert sizes[0] <= 40


def example_one_like(history: str, tol: float = 1e-9) -> FieldModel:
    g = Grid(20, 20)
    src = PointSource((0.8, 0.2), lambda t: 20.0 * math.exp(-t))
    return FieldModel(
        g,
        diffusivity=0.01,
        dt=0.002,
        alpha=0.7,
        boundary=Neumann(),
        source=src,
        history=history,
        tolerance=tol,
    )


@pytest.mark.parametrize("tol", [1e-6, 1e-9])
def test_fast_history_matches_exact_after_1000_steps(tol):
    fast, exact = example_one_like("fast", tol), example_one_like("exact")
    for _ in range(1000):
        fast.step()
        exact.step()
    rel = np.abs(fast.values - exact.values).max() / np.abs(exact.values).max()
    assert rel <= 10 * tol
    assert fast.history.nbytes < exact.history.nbytes / 10


def riemann_liouville(alpha: float, rate, t: float) -> float:
    """I^alpha r(t) = 1/Gamma(alpha) int_0^t (t - s)^(alpha - 1) r(s) ds, by weighted quadrature."""
    val, _ = quad(rate, 0.0, t, weight="alg", wvar=(0.0, alpha - 1.0), epsabs=1e-13, epsrel=1e-12)
    return val / math.gamma(alpha)


def test_amount_follows_integral_of_rate_for_alpha_one():
    rate = lambda t: 20.0 * math.exp(-t)  # noqa: E731
    m = FieldModel(
        Grid(24, 24), diffusivity=0.01, dt=1e-3, boundary=Neumann(), source=PointSource((0.8, 0.2), rate)
    )
    m.advance(1.0)
    # backward Euler deposits r(t_n) dt per step: the right-endpoint sum of the integral
    riemann = sum(rate(0.001 * n) * 0.001 for n in range(1, 1001))
    assert m.amount() == pytest.approx(riemann, rel=1e-12)
    assert m.amount() == pytest.approx(20.0 * (1 - math.exp(-1.0)), rel=1e-3)


@pytest.mark.parametrize("alpha", [0.5, 0.7, 0.9])
def test_amount_follows_riemann_liouville_integral_of_rate(alpha):
    # homogeneous Neumann: the integral of the Laplacian vanishes, so D^alpha A(t) = r(t) and
    # A(t) = I^alpha r (t): the total amount is a direct check of the fractional memory.
    rate = lambda t: 20.0 * math.exp(-t)  # noqa: E731
    exact = riemann_liouville(alpha, rate, 1.0)
    dts = [0.02, 0.01, 0.005, 0.0025]
    errors = []
    for dt in dts:
        src = PointSource((0.8, 0.2), rate)
        m = FieldModel(Grid(4, 4), diffusivity=0.01, dt=dt, alpha=alpha, boundary=Neumann(), source=src)
        m.advance(1.0)
        errors.append(abs(m.amount() - exact) / exact)
    # measured: 1.2e-3..1.6e-3 at dt = 0.0025, first order (the source is taken at t_n)
    assert errors[-1] < 2e-3
    orders = np.log(np.array(errors[:-1]) / errors[1:]) / np.log(2.0)
    assert np.all(np.abs(orders - 1.0) < 0.1), orders


def test_parallel_and_serial_soe_kernels_agree(rng):
    """The threaded SOE update (used from 1024^2 nodes) computes what the serial one does, and
    both the update they claim, with d = new - old formed inside."""
    from cropduster.field.history import soe_change_parallel, soe_change_serial

    h = rng.uniform(-1, 1, (5000, 37))
    decay, gain, weights = rng.uniform(0, 1, 37), rng.uniform(0, 1, 37), rng.uniform(0, 1, 37)
    new = rng.uniform(-1, 1, (50, 100))
    grid = rng.uniform(-1, 1, (52, 102))
    old = grid[1:-1, 1:-1]  # the interior of a grid, as a Dirichlet model's unknowns
    d = (new - old).ravel()
    expect = decay * h + gain * d[:, None]
    h2, out1, out2 = h.copy(), np.empty(5000), np.empty(5000)
    soe_change_serial(h, decay, gain, weights, new.ravel(), old.ravel(), out1)
    soe_change_parallel(h2, decay, gain, weights, new.ravel(), old.ravel(), out2)
    np.testing.assert_array_equal(h, h2)
    np.testing.assert_allclose(out1, out2, rtol=1e-13, atol=1e-13)
    np.testing.assert_allclose(h, expect, rtol=1e-15, atol=1e-15)
    np.testing.assert_allclose(out1, h @ weights, rtol=1e-12)


def test_push_change_is_push_of_the_difference(rng):
    """push_change(new, old) leaves each history as push(new - old) does: the same memory term,
    step after step (the exact store's growth included)."""
    from cropduster.field.history import HISTORIES

    for name in ("exact", "fast"):
        kind = HISTORIES[name]
        a = kind(0.6, 0.01, (6, 7), tolerance=1e-9, horizon=2.0)
        b = kind(0.6, 0.01, (6, 7), tolerance=1e-9, horizon=2.0)
        for _ in range(70):  # past the exact store's first 64 rows
            new, old = rng.uniform(-1, 1, (6, 7)), rng.uniform(-1, 1, (8, 9))[1:-1, 1:-1]
            a.push(new - old)
            b.push_change(new, old)
            np.testing.assert_array_equal(a.sum(), b.sum())
