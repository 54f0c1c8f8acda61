"""The estimator's accuracy targets on missions built here: at 5 % noise its block error is at
most half the better baseline's (linear + nearest, oracle-smoothed thin-plate RBF), on dense and sparse
meshes, for Caputo, Dirichlet and Riesz models; its +-2 std band covers the truth; and it finds two
unannounced sources, one of which stops halfway. Tolerances: the measured figure (in the comment)
with a margin for other seeds; the target itself (half the better baseline) is exact."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import pytest

from cropduster.estimator.evaluation import accuracy, square_mission

SMOOTHINGS = (0.01, 0.1, 1.0, 10.0)  # the best RBF smoothing of these is chosen per run (oracle)

CASES = {
    # name: (mission keywords, measured estimate block error, measured estimate/best-baseline)
    "example-I-29x29": (dict(alpha=0.7, nx=60, mesh=29), 0.151, 0.322),
    "example-I-8x8": (dict(alpha=0.7, nx=60, mesh=8), 0.118, 0.239),
    "dirichlet-8x8": (
        dict(
            alpha=0.9,
            boundary="dirichlet",
            nx=50,
            mesh=8,
            sources=[("position_m = [0.35, 0.6]", '"10*exp(-0.5*t)"')],
        ),
        0.103,
        0.304,
    ),
    "riesz-1.7-8x8": (
        dict(beta=1.7, boundary="dirichlet", nx=50, mesh=8, sources=[("position_m = [0.6, 0.55]", '"8"')]),
        0.271,
        0.324,
    ),
}


@pytest.mark.slow
@pytest.mark.parametrize("name", list(CASES))
def test_half_the_better_baseline_at_5_percent_noise(name):
    kw, block, ratio = CASES[name]
    m = square_mission(t_end=3.0, **kw)
    a = accuracy(m, noise_fraction=0.05, snapshots_s=[1.0, 2.0, 3.0], smoothings=SMOOTHINGS)
    best = min(a.linear_block, a.rbf_block)
    assert a.estimate_block <= 0.5 * best  # the target
    assert a.estimate_block == pytest.approx(block, rel=0.3)
    assert a.estimate_block / best == pytest.approx(ratio, rel=0.3)
    assert a.estimate_node < min(a.linear_node, a.rbf_node)
    assert 0.9 <= a.coverage <= 1.0  # measured 0.96 .. 0.995


def _bench():
    path = Path(__file__).resolve().parents[2] / "bench" / "estimator_accuracy.py"
    spec = importlib.util.spec_from_file_location("estimator_accuracy", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


@pytest.mark.slow
def test_finds_two_unannounced_sources_one_stopping_halfway():
    """A: rate 6 until t = 3, then off; B: rate 3 from t = 1. Measured (8x8, 5 % noise): amounts near
    each within 5 % of the truth; rate near A 6.4-6.8 while on, |rate| < 0.1 after; near B 3.2-3.4."""
    _, rows = _bench().unseen_rows(mesh=8, noise_fraction=0.05, times=(2.0, 2.9, 4.0, 6.0))
    for t, a_true, a_est, b_true, b_est, a_rate, b_rate in rows:
        assert a_est == pytest.approx(a_true, rel=0.1), t
        assert b_est == pytest.approx(b_true, rel=0.1), t
        assert b_rate == pytest.approx(3.0, rel=0.2), t
        if t < 3.0:
            assert a_rate == pytest.approx(6.0, rel=0.2), t
        else:
            assert abs(a_rate) < 0.1 * 6.0, t
