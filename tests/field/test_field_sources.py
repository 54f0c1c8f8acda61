"""Sources and sprays are conserved amounts; the trapezoid amount is conserved by Neumann walls."""

from __future__ import annotations

import math

import numpy as np
import pytest

from cropduster.field import Dirichlet, FieldModel, Grid, Neumann, PointSource, Robin, Spray


@pytest.mark.parametrize("alpha", [1.0, 0.6])
def test_homogeneous_neumann_conserves_amount(alpha, rng):
    g = Grid(30, 22, width=1.3, height=0.9)
    m = FieldModel(g, diffusivity=0.05, dt=0.01, alpha=alpha, boundary=Neumann(), initial=rng.random(g.shape))
    a0 = m.amount()
    m.advance(1.0)
    assert abs(m.amount() - a0) <= 1e-12 * a0


@pytest.mark.parametrize("n", [7, 16, 33])
def test_point_deposit_integral_equals_rate_anywhere(n, rng):
    g = Grid(n, n + 3, width=2.0, height=1.0)
    for p in rng.uniform([0, 0], [2.0, 1.0], size=(20, 2)).tolist() + [[0.0, 0.0], [2.0, 1.0], [2.0, 0.37]]:
        f = PointSource(tuple(p), 3.5)(g, 0.0)
        assert g.integrate(f) == pytest.approx(3.5, rel=1e-13)


def test_moving_source_deposits_the_same_amount_on_different_meshes():
    path = lambda t: (0.1 + 0.8 * t, 0.5 + 0.3 * math.sin(5 * t))  # noqa: E731
    rate = lambda t: 2.0 + math.cos(3 * t)  # noqa: E731
    amounts = []
    for n in (9, 20, 41):
        m = FieldModel(
            Grid(n, n), diffusivity=0.01, dt=0.01, boundary=Neumann(), source=PointSource(path, rate)
        )
        m.advance(1.0)
        amounts.append(m.amount())
    expected = sum(rate(0.01 * k) * 0.01 for k in range(1, 101))
    assert np.allclose(amounts, expected, rtol=1e-12)
    # and the mass follows the source: the peak lies near the path's end
    j, i = np.unravel_index(np.argmax(m.values), m.values.shape)
    assert abs(m.grid.x[j, i] - path(1.0)[0]) < 0.15


def test_spray_footprint_is_conserved_and_mesh_independent():
    for n in (10, 25, 60):
        g = Grid(n, n)
        for r in (0.0, 0.03, 0.2):
            assert g.integrate(Spray((0.41, 0.52), 1.0, r).footprint(g)) == pytest.approx(1.0, rel=1e-13)


def test_spray_removes_rate_times_dt_when_pest_is_plentiful():
    g = Grid(20, 20)
    m = FieldModel(g, diffusivity=0.01, dt=0.01, boundary=Neumann(), initial=5.0)
    a0 = m.amount()
    removed = m.step([Spray((0.5, 0.5), 2.0, 0.1), Spray((0.2, 0.7), 1.0, 0.0)])
    assert removed == pytest.approx([0.02, 0.01], rel=1e-12)
    assert m.amount() == pytest.approx(a0 - 0.03, rel=1e-12)


@pytest.mark.parametrize("alpha", [1.0, 0.7])
@pytest.mark.parametrize("boundary", [Neumann(), Dirichlet(0.0)], ids=["neumann", "dirichlet"])
def test_spray_never_removes_more_than_is_there(alpha, boundary):
    g = Grid(24, 24)
    src = PointSource((0.3, 0.3), 1.0)
    m = FieldModel(g, diffusivity=0.01, dt=0.01, alpha=alpha, boundary=boundary, source=src, initial=0.1)
    total = 0.0
    for _ in range(50):
        before = m.amount()
        removed = m.step([Spray((0.3, 0.3), 1e3, 0.15), Spray((0.7, 0.6), 50.0, 0.05)])
        assert np.all(removed >= 0) and np.all(removed <= np.array([1e3, 50.0]) * 0.01 + 1e-15)
        # the sink is cut to what is there *before* the step, plus what the source adds
        assert removed.sum() <= before + 0.01 * 1.0 + 1e-12
        total += removed.sum()
    assert total > 0
    # clipping the implicit undershoot to zero adds back only round-off-sized pest
    assert 0.0 <= m.clipped <= 1e-6 * total


def test_spray_mass_balance_is_exact_for_alpha_one():
    # Neumann walls, alpha = 1: amount(t+dt) = amount(t) + source*dt - removed + clipped, exactly
    g = Grid(30, 30)
    m = FieldModel(
        g, diffusivity=0.01, dt=0.01, boundary=Neumann(), source=PointSource((0.6, 0.4), 2.0), initial=0.05
    )
    for _ in range(100):
        before, clipped = m.amount(), m.clipped
        removed = m.step([Spray((0.6, 0.4), 5.0, 0.12), Spray((0.2, 0.8), 1.0, 0.1)])
        assert m.amount() == pytest.approx(before + 0.02 - removed.sum() + (m.clipped - clipped), abs=1e-12)
    assert m.values.min() >= 0.0


@pytest.mark.parametrize("alpha", [0.6, 0.8])
def test_constant_sink_under_caputo_memory_follows_riemann_liouville(alpha):
    # no source, Neumann walls, pest everywhere (the cap never binds): D^alpha A = -R, so
    # A(t) = A0 - R t^alpha / Gamma(1 + alpha) while the sprays applied R t in total.
    g = Grid(16, 16)
    R, dt = 0.5, 0.0025
    m = FieldModel(g, diffusivity=0.01, dt=dt, alpha=alpha, boundary=Neumann(), initial=10.0)
    applied = 0.0
    while m.t < 1.0 - dt / 2:
        applied += m.step([Spray((0.5, 0.5), R, 0.3)]).sum()
    assert applied == pytest.approx(R * 1.0, rel=1e-12)
    expected = 10.0 - R / math.gamma(1 + alpha)
    # measured 4.4e-5 (alpha 0.6) and 4.7e-5 (0.8) at dt = 0.0025, halving with dt (first order)
    assert m.amount() == pytest.approx(expected, rel=1e-4)


def test_values_are_read_only_and_sample_interpolates():
    g = Grid(10, 10)
    m = FieldModel(g, diffusivity=0.01, dt=0.1, boundary=Neumann(), initial=g.x + 2 * g.y)
    with pytest.raises(ValueError):
        m.values[0, 0] = 1.0
    pts = np.array([[0.05, 0.05], [0.33, 0.71], [1.0, 1.0]])
    assert m.sample(pts) == pytest.approx(pts[:, 0] + 2 * pts[:, 1], rel=1e-12)
    with pytest.raises(ValueError, match="points"):
        m.sample(np.array([[1.2, 0.5]]))


INVALID = [
    (dict(alpha=0.0), "alpha"),
    (dict(alpha=-0.5), "alpha"),
    (dict(alpha=1.2), "alpha"),
    (dict(alpha=float("nan")), "alpha"),
    (dict(beta=1.0), "beta"),
    (dict(beta=2.5), "beta"),
    (dict(dt=0.0), "dt"),
    (dict(dt=-1e-3), "dt"),
    (dict(diffusivity=0.0), "diffusivity"),
    (dict(diffusivity=-0.01), "diffusivity"),
    (dict(initial=np.zeros((5, 5))), "initial"),
    (dict(initial=np.full((11, 11), np.nan)), "initial"),
    (dict(initial=float("inf")), "initial"),
    (dict(beta=1.5, boundary=Neumann()), "boundary"),
    (dict(beta=1.5, boundary=Robin(0.1, -1.0)), "boundary"),
    (dict(beta=1.5, boundary=Dirichlet(1.0)), "boundary"),
    (dict(boundary="neumann"), "boundary"),
    (dict(history="approximate"), "history"),
    (dict(tolerance=0.0), "tolerance"),
    (dict(source=42), "source"),
]


@pytest.mark.parametrize(("kwargs", "name"), INVALID)
def test_invalid_input_names_the_parameter(kwargs, name):
    args = dict(diffusivity=0.01, dt=0.01) | kwargs
    with pytest.raises(ValueError, match=name):
        FieldModel(Grid(10, 10), **args)


@pytest.mark.parametrize(
    ("make", "name"),
    [
        (lambda: Grid(1, 10), "nx"),
        (lambda: Grid(10, 2.5), "ny"),
        (lambda: Grid(10, 10, width=-1.0), "width"),
        (lambda: Dirichlet(float("nan")), "Dirichlet.value"),
        (lambda: Neumann(float("inf")), "Neumann.flux"),
        (lambda: Spray((0.5, 0.5), -1.0), "Spray.rate"),
        (lambda: Spray((0.5, float("nan")), 1.0), "Spray.position"),
    ],
)
def test_invalid_parts_name_the_parameter(make, name):
    with pytest.raises(ValueError, match=name.replace(".", r"\.")):
        make()


def test_robin_feeding_pest_in_warns():
    with pytest.warns(UserWarning, match="c2"):
        Robin(0.0, 0.5)


def test_spray_patch_is_the_footprint_where_it_is_not_zero(rng):
    """Spray.patch holds every non-zero node of the footprint (a disc, or the bilinear cell of
    a disc too small to hold a node), and the footprint is zero outside it."""
    for n in (20, 64, 128):
        g = Grid(n, n)
        for _ in range(40):
            s = Spray(tuple(rng.uniform(0, 1, 2)), 1.0, float(rng.choice([0.0, 0.003, 0.05, 0.4])))
            rows, cols, values = s.patch(g)
            full = s.footprint(g)
            assert np.array_equal(full[rows, cols], values)
            outside = full.copy()
            outside[rows, cols] = 0.0
            assert not outside.any()
            assert g.integrate(full) == pytest.approx(1.0, rel=1e-12)


def test_step_sources_are_source_rate_to_the_bit():
    """The step's point sources (written into kept grids, only their patches cleared) are
    source_rate's sum at every step: two sources sharing a cell, one moving across cells, for
    backward Euler and for Crank-Nicolson (which reads the last step's source)."""
    srcs = [
        PointSource((0.8, 0.2), lambda t: 20.0 * math.exp(-t)),
        PointSource(lambda t: (0.3 + 2.0 * t, 0.5), 5.0),
        PointSource((0.81, 0.21), -3.0),
    ]
    for beta in (2.0, 1.7):
        m = FieldModel(Grid(30, 24), diffusivity=0.01, dt=0.002, beta=beta, source=srcs)
        for _ in range(40):
            m.step()
            assert np.array_equal(m.last_source, m.source_rate(m.t))
