"""The estimator against independent truths: the source-free model, the field model's own sinks,
a truth it must converge to, and the clock rule."""

from __future__ import annotations

import numpy as np
import pytest

from cropduster.config import load_mission
from cropduster.estimator.evaluation import square_mission as case
from cropduster.estimator.evaluation import truth_run
from cropduster.estimator.filter import Estimator
from cropduster.field import Spray
from cropduster.scenario import build_field_model
from cropduster.sensors import Reading

ORDERS = [
    (1.0, 2.0, "neumann"),
    (0.7, 2.0, "neumann"),
    (0.5, 2.0, "dirichlet"),
    (0.8, 2.0, "robin"),
    (1.0, 1.6, "dirichlet"),
    (0.7, 1.5, "dirichlet"),
]


def test_interface_on_the_bundled_demo():
    m = load_mission("missions/demo-field.toml")
    est = Estimator(m)
    shape = (m.model.ny + 1, m.model.nx + 1)
    assert est.mean.shape == shape and est.std.shape == shape
    assert est.t_s == 0.0 and est.amount() == 0.0
    xy = m.sensors.positions_m[:3]
    est.update(2.0, [Reading(i, 2.0, float(x), float(y), 1.0) for i, (x, y) in enumerate(xy)])
    assert est.t_s == 2.0 and (est.mean >= 0).all() and est.amount() > 0


@pytest.mark.parametrize(("alpha", "beta", "boundary"), ORDERS)
def test_no_readings_is_the_source_free_model(alpha, beta, boundary):
    m = case(
        alpha=alpha,
        beta=beta,
        boundary=boundary,
        nx=24,
        overrides=("model.initial=0.5",) if boundary == "neumann" else (),
    )
    est = Estimator(m)
    ref = build_field_model(m, sources=False)
    bump = [Spray((0.3, 0.6), 0.2, 0.1)]
    for n in range(1, 31):
        sprays = bump if n % 3 == 0 else ()
        est.update(n * 0.02, [], sprays=sprays)
        ref.advance(n * 0.02, sprays=sprays)
    np.testing.assert_allclose(est.mean, np.maximum(ref.values, 0.0), rtol=0, atol=1e-13)


@pytest.mark.parametrize(("alpha", "beta", "boundary"), ORDERS[:4])
def test_reported_sprays_track_a_sprayed_truth(alpha, beta, boundary):
    """A truth sprayed at its source: the estimator told of the sprays follows it; one not told
    must explain the missing pest by its readings alone and is further off."""
    m = case(alpha=alpha, beta=beta, boundary=boundary, nx=24, noise=0.2, t_end=1.0)
    told, blind = Estimator(m), Estimator(m)
    spray = [Spray((0.8, 0.2), 4.0, 0.1)]
    for snap in truth_run(m, sprays=spray):
        told.update(snap.t_s, snap.readings, sprays=spray)
        blind.update(snap.t_s, snap.readings)
    truth, g = snap.truth, told.grid
    near = (g.x - 0.8) ** 2 + (g.y - 0.2) ** 2 <= 0.2**2
    err_told = np.abs(told.mean - truth)[near].sum()
    err_blind = np.abs(blind.mean - truth)[near].sum()
    # seeded, deterministic: measured 0.957 (alpha 0.7) .. 0.978 (alpha 0.5, Dirichlet); ignoring the
    # sprays gives 1, applying them twice makes it worse than blind
    assert err_told < 0.99 * err_blind


def test_sprays_without_readings_match_the_model_exactly():
    m = case(alpha=0.7, nx=24, overrides=("model.initial=2.0",))
    est = Estimator(m)
    ref = build_field_model(m, sources=False)
    spray = [Spray((0.4, 0.5), 1.0, 0.15), Spray((0.7, 0.2), 0.5, 0.0)]
    for n in range(1, 21):
        est.update(n * 0.02, [], sprays=spray)
        removed = ref.advance(n * 0.02, sprays=spray)
        assert removed.sum() > 0
    np.testing.assert_allclose(est.mean, ref.values, rtol=0, atol=1e-13)
    assert ref.amount() < 2.0 - 0.1


def test_exact_readings_everywhere_converge_to_the_truth():
    """A reading at every grid node, noise 0: the estimate converges to the truth (Example I's
    source, unknown to the estimator)."""
    m = case(alpha=0.7, nx=16, mesh=17, t_end=1.0)  # 289 sensors, moved onto the 17 x 17 nodes
    g = build_field_model(m).grid
    nodes = np.column_stack([g.x.ravel(), g.y.ravel()])
    est = Estimator(m)
    truth = build_field_model(m)
    errs = []
    for n in range(1, 51):
        t = n * 0.02
        truth.advance(t)
        vals = truth.values.ravel()
        est.update(
            t,
            [
                Reading(k, t, float(x), float(y), float(v))
                for k, ((x, y), v) in enumerate(zip(nodes, vals, strict=True))
            ],
        )
        errs.append(np.abs(est.mean - truth.values).max() / truth.values.max())
    # noise 0 means exact to 0.1 % of the peak reading (the estimator's stated floor): measured max
    # node error 1.4e-3 of the peak after 1 time unit while the source still grows the field
    assert max(errs[5:]) < 3e-3


def test_std_is_lower_near_readings():
    m = case(alpha=0.8, nx=30, noise=0.5)
    est = Estimator(m)
    pos = [(0.2, 0.2), (0.25, 0.3), (0.3, 0.2)]
    for n in range(1, 61):
        est.update(n * 0.02, [Reading(k, n * 0.02, x, y, 2.0 + 0.1 * k) for k, (x, y) in enumerate(pos)])
    g = est.grid
    near = est.std[round(0.25 / g.hy), round(0.25 / g.hx)]
    far = est.std[round(0.9 / g.hy), round(0.9 / g.hx)]
    assert near < 0.5 * far


def test_unix_and_simulated_clocks_give_the_same_estimate():
    m = case(alpha=0.7, nx=24, noise=0.3, t_end=0.4)
    sim, unix = Estimator(m), Estimator(m)
    for s, u in zip(truth_run(m), truth_run(m, clock_offset_s=1_765_800_000.0), strict=True):
        sim.update(s.t_s, s.readings)
        unix.update(u.t_s, u.readings)
    assert sim.counts["accepted"] == unix.counts["accepted"] > 0
    np.testing.assert_allclose(unix.mean, sim.mean, rtol=0, atol=1e-12 * sim.mean.max())
    np.testing.assert_allclose(unix.std, sim.std, rtol=0, atol=1e-12 * sim.std.max())


def test_time_must_not_go_back():
    est = Estimator(case(nx=10))
    est.update(0.1, [])
    with pytest.raises(ValueError, match="t_s"):
        est.update(0.05, [])


def test_inverse_diagonal_from_the_cholesky_factor(rng):
    """The analysis variances come from diag(A^-1) by one triangular inverse of A's Cholesky
    factor: the diagonal numpy's full inverse gives, reading only the upper triangle."""
    from scipy.linalg import cho_factor

    from cropduster.estimator.filter import _inverse_diagonal

    m = rng.standard_normal((120, 120))
    a = m @ m.T + 5.0 * np.eye(120)
    c, _ = cho_factor(a.copy(), lower=False, overwrite_a=False, check_finite=False)
    c[np.tril_indices(120, -1)] = np.nan  # whatever lies below the factor is not read
    np.testing.assert_allclose(_inverse_diagonal(c), np.diag(np.linalg.inv(a)), rtol=1e-10)
