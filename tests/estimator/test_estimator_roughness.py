"""The demo's estimate without chequered ringing: over the demo's last 240 s (the closed loop in
process: truth, ground and drone sensors, the Controller on the model estimator) the estimate is
about as rough as the truth it estimates, measured two ways against the truth on the same grid."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import numpy as np
import pytest

from cropduster.estimator.evaluation import roughness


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


@pytest.mark.slow
def test_the_demos_estimate_is_no_rougher_than_its_truth_over_the_last_240_s():
    """Before: total variation 2.0 x the truth's on average from t = 360 s and Laplacian energy 59 x
    (the ringing of docs/figures/demo-snapshots.png), node error 0.23. Measured now (seed 1): 1.14,
    4.0, 0.058; seeds 2 and 3: TV 1.14 / 1.19."""
    rows = np.array(_bench().demo_rows(from_s=360.0))
    assert len(rows) == 121 and rows[0, 0] == pytest.approx(360.0) and rows[-1, 0] == pytest.approx(600.0)
    tv, hf, err = rows[:, 1:].mean(axis=0)
    assert tv <= 1.3
    assert hf <= 10.0
    assert err <= 0.1
