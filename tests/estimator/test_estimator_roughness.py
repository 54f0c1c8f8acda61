"""The demo's estimate without chequered ringing: over the demo's last 240 s (the closed loop in
process: truth, ground and drone sensors, the Controller on the model estimator) the estimate has
no more chequer on the control grid than the truth it estimates, and is about as rough, measured
against the truth on the same grid; the same holds for the estimator alone on the demo's truth."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import numpy as np
import pytest

from cropduster.config import load_mission
from cropduster.estimator.evaluation import chequer_energy, node_error, roughness, truth_run
from cropduster.estimator.filter import Estimator, source_smoother
from cropduster.field import Grid

DEMO = Path(__file__).resolve().parents[2] / "missions" / "demo-field.toml"


def _bench():
    path = Path(__file__).resolve().parents[2] / "bench" / "estimator_roughness.py"
    spec = importlib.util.spec_from_file_location("estimator_roughness", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_roughness_of_a_smooth_field_and_of_a_chequer():
    """Analytic: a linear ramp has TV = its rise per row and column summed and no Laplacian; a
    chequer of amplitude a on n x n nodes has TV 2 n (n - 1) 2a and (n - 2)^2 Laplacians of 8a."""
    n = 9
    j, i = np.indices((n, n))
    tv, hf = roughness(0.5 * i)
    assert tv == pytest.approx(n * (n - 1) * 0.5) and hf == pytest.approx(0.0, abs=1e-24)
    tv, hf = roughness(3.0 * (-1.0) ** (i + j))
    assert tv == pytest.approx(2 * n * (n - 1) * 6.0) and hf == pytest.approx((n - 2) ** 2 * 24.0**2)


def test_chequer_energy_of_a_coarse_chequer_and_of_smooth_fields():
    """Analytic: a chequer of amplitude a on the coarse nodes (every third fine node, the fine nodes
    between linear) has energy a^2 per interior coarse node; f(x) + g(y), however curved, none; a
    ripple of three fine cells' period, which the coarse nodes sample as a constant, none."""
    fine, coarse = Grid(60, 45, width=1.2, height=0.9), Grid(20, 15, width=1.2, height=0.9)
    jc, ic = np.indices(coarse.shape)
    cheq = 2.5 * (-1.0) ** (ic + jc)
    # the coarse chequer prolonged onto the fine grid (bilinear: exact at the coarse nodes)
    fx, fy = np.meshgrid(np.arange(61) / 3.0, np.arange(46) / 3.0)
    i0, j0 = np.minimum(fx.astype(int), 19), np.minimum(fy.astype(int), 14)
    ax, ay = fx - i0, fy - j0
    v = (
        (1 - ax) * (1 - ay) * cheq[j0, i0]
        + ax * (1 - ay) * cheq[j0, i0 + 1]
        + (1 - ax) * ay * cheq[j0 + 1, i0]
        + ax * ay * cheq[j0 + 1, i0 + 1]
    )
    assert chequer_energy(fine, v, coarse) == pytest.approx(19 * 14 * 2.5**2)
    assert chequer_energy(fine, np.sin(7 * fine.x) + fine.y**3, coarse) == pytest.approx(0.0, abs=1e-20)
    j, i = np.indices(fine.shape)
    ripple = 4.0 + np.cos(2 * np.pi * i / 3) * np.cos(2 * np.pi * j / 3)
    assert chequer_energy(fine, ripple, coarse) == pytest.approx(0.0, abs=1e-20)


def test_the_source_smoother_damps_the_chequer_and_keeps_the_sum_and_a_ramp():
    """Analytic: (1 - k) I + k S with S = binomial [1 2 1] / 4 per axis takes a chequer to 1 - k of
    itself at the interior nodes, keeps a constant, a linear ramp inside, and any field's sum."""
    c = Grid(20, 15, width=1.02, height=0.755)
    j, i = np.indices(c.shape)
    k = 0.25
    s = source_smoother(c, k)
    cheq = ((-1.0) ** (i + j)).ravel()
    out = (s @ cheq).reshape(c.shape)
    np.testing.assert_allclose(out[1:-1, 1:-1], (1 - k) * cheq.reshape(c.shape)[1:-1, 1:-1], rtol=1e-12)
    np.testing.assert_allclose(s @ np.full(c.shape[0] * c.shape[1], 3.0), 3.0, rtol=1e-12)
    ramp = (2.0 * i + 0.5 * j).ravel()
    np.testing.assert_allclose((s @ ramp).reshape(c.shape)[1:-1, 1:-1], ramp.reshape(c.shape)[1:-1, 1:-1])
    rng = np.random.default_rng(3)
    field = rng.normal(size=c.shape[0] * c.shape[1])
    assert float(np.sum(s @ field)) == pytest.approx(float(np.sum(field)), rel=1e-12)
    with pytest.raises(ValueError, match="source_smoothing"):
        Estimator(load_mission(DEMO), source_smoothing=1.5)


@pytest.mark.slow
def test_the_estimator_alone_on_the_demos_truth_has_no_chequer():
    """The estimator on the demo's truth sampled by its ground sensors (no drones, no sprays),
    t = 240..360 s every 10 s. Before: chequer energy on the control grid 5.2 x the truth's on
    average, growing to 10.9 x at 360 s (node error 0.037). Measured now: 0.14 (node error 0.016)."""
    m = load_mission(DEMO, ["run.t_end_s=360"])
    est = Estimator(m)
    ratios, errors = [], []
    for snap in truth_run(m, seed=1):
        est.update(snap.t_s, snap.readings)
        if snap.t_s >= 240.0 - 1e-9 and round(snap.t_s) % 10 == 0:
            truth_chequer = chequer_energy(est.grid, snap.truth, est.control)
            ratios.append(chequer_energy(est.grid, est.mean, est.control) / truth_chequer)
            errors.append(node_error(est.mean, snap.truth))
    assert len(ratios) == 13
    assert np.mean(ratios) <= 1.0 and max(ratios) <= 1.0
    assert np.mean(errors) <= 0.025


@pytest.mark.slow
def test_the_demos_estimate_is_no_rougher_than_its_truth_over_the_last_240_s():
    """Before (seed 1): chequer energy on the control grid 22.8 x the truth's on average from
    t = 360 s, 63 x at 600 s (the ringing of docs/figures/demo-snapshots.png), TV 1.14, Laplacian
    energy 4.0, node error 0.058. Measured now: 0.23 (0.29 at 600 s), TV 0.98, Laplacian energy
    0.2, node error 0.015 (docs/results.md, the demo's estimate) with the drones' tanks run dry;
    with each drone refilled at 15 % (the default, the drones away from the hotspot in turn):
    0.49 on average, 2.02 at worst."""
    rows = np.array(_bench().demo_rows(from_s=360.0))
    assert len(rows) == 121 and rows[0, 0] == pytest.approx(360.0) and rows[-1, 0] == pytest.approx(600.0)
    chequer, tv, hf, err = rows[:, 1:].mean(axis=0)
    assert chequer <= 1.0 and rows[:, 1].max() <= 3.0
    assert tv <= 1.3
    assert hf <= 10.0
    assert err <= 0.1
