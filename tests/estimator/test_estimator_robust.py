"""The estimator against readings it must not believe: Huber gating, the guarded factorisation,
the bound on the estimate, and the default believable reading (cropduster.estimator.robust).
The defects: one reading of 1e8 crashed the planner (LinAlgError), and 40 invented readings of
2000 inside the demo's no-spray zone made the estimate diverge to ~1e21."""

from __future__ import annotations

import logging

import numpy as np
import pytest

from cropduster.config import load_mission
from cropduster.estimator import filter as estimator_filter
from cropduster.estimator.evaluation import square_mission, truth_run
from cropduster.estimator.filter import Estimator
from cropduster.estimator.robust import (
    BOUND_FACTOR,
    MAX_VALUE_FACTOR,
    default_max_value,
    factorise,
    huber_gate,
)
from cropduster.estimator.sources import make_density
from cropduster.sensors import Reading


def _demo(t_end_s: float):
    return load_mission("missions/demo-field.toml", [f"run.t_end_s={t_end_s}"])


def test_huber_gate_clips_beyond_k_std_and_drops_non_finite():
    d = np.array([0.5, -3.0, 10.0, -40.0, np.nan, np.inf])
    s = np.array([1.0, 1.0, 2.0, 5.0, 1.0, 1.0])
    gate = huber_gate(d, s, k=4.0)
    np.testing.assert_array_equal(gate.d, [0.5, -3.0, 8.0, -20.0, 0.0, 0.0])
    np.testing.assert_allclose(gate.weight, [1.0, 1.0, 0.8, 0.5, 0.0, 0.0])
    assert gate.downweighted == 4


def test_factorise_refuses_what_is_not_positive_definite(caplog):
    with caplog.at_level(logging.WARNING, logger="cropduster.estimator.robust"):
        assert factorise(np.array([[1.0, 2.0], [2.0, 1.0]])) is None
        assert factorise(np.array([[np.inf, 0.0], [0.0, 1.0]])) is None
    assert sum("keeps the forecast" in r.getMessage() for r in caplog.records) == 2
    a = np.array([[4.0, 2.0], [2.0, 3.0]])
    c = factorise(a.copy())
    np.testing.assert_allclose(np.triu(c).T @ np.triu(c), a)


def test_a_failed_analysis_keeps_the_forecast_and_says_so(monkeypatch, caplog):
    """Every factorisation fails: the estimate is exactly the source-free forecast (what an
    estimator told nothing predicts), no exception escapes, and each fallback is counted."""
    m = square_mission(alpha=0.7, nx=24, noise=0.2, t_end=0.2, overrides=("model.initial=0.5",))
    monkeypatch.setattr(estimator_filter, "factorise", lambda a: None)
    est, blind = Estimator(m), Estimator(m)
    for snap in truth_run(m):
        est.update(snap.t_s, snap.readings)
        blind.update(snap.t_s, [])
    assert est.counts["accepted"] > 0 and est.fallbacks == 10
    np.testing.assert_allclose(est.mean, blind.mean, rtol=0, atol=1e-13)
    assert (est.std > 0).all()


def test_one_reading_of_1e8_does_not_crash_the_planner():
    """Defect 3: the planner's density source (control.estimator = "model") takes one reading of
    1e8 from an unknown id at a sensor's position. Before: LinAlgError from the Cholesky, the
    mission aborted. Now the gate clips it to 4 forecast std: the estimate stays finite, the
    largest accepted reading is the field's own (~410), and the estimate keeps tracking the truth."""
    m = _demo(100.0)
    density = make_density(m)
    est = density.estimator
    x, y = map(float, m.sensors.positions_m[3])
    highest = 0.0
    for snap in truth_run(m):
        readings = list(snap.readings)
        if abs(snap.t_s - 52.0) < 1e-9:
            readings.append(Reading(999, snap.t_s, x, y, 1e8))
        density.update(snap.t_s, readings)  # before: LinAlgError here at t = 52 s
        highest = max(highest, float(est.mean.max()))
        assert np.isfinite(est.mean).all()
    assert highest <= est.bound
    truth = est.grid.integrate(snap.truth)
    assert est.fallbacks == 0
    assert est.bound < BOUND_FACTOR * 1e3  # the 1e8 was not accepted (measured peak 409.7)
    # measured: 12.83 against the truth's 12.86
    assert est.amount() == pytest.approx(truth, rel=0.02)


def test_forty_invented_readings_cannot_make_the_estimate_diverge():
    """Defect 4 (the estimator's part): 40 invented ids inside the no-spray zone report 2000 every
    period from t = 20 s. Before: the estimate grew to ~1e28 by t = 200 s. The estimator cannot
    tell 40 consistent liars from a plume (sensors/ authenticates them), but its estimate stays
    finite and at most BOUND_FACTOR x the largest accepted reading, and the hotspot far from the
    zone is still tracked."""
    m = _demo(200.0)
    est = Estimator(m)
    zone = m.field.no_spray[0].centroid
    rng = np.random.default_rng(0)
    fake = np.column_stack([zone.x + rng.uniform(-8, 8, 40), zone.y + rng.uniform(-5, 5, 40)])
    hotspot = est.grid.x > 0.5  # model units: the east half, 90 m and more from the zone
    for snap in truth_run(m):
        readings = list(snap.readings)
        if snap.t_s >= 20.0:
            readings += [
                # mobile ids (a drone's collocated sensor is bound to no position): what the
                # sensor registry still lets through, so the estimator's own rule is what holds
                Reading(f"drone-{k + 1}", snap.t_s, float(px), float(py), 2000.0)
                for k, (px, py) in enumerate(fake)
            ]
        est.update(snap.t_s, readings)
        assert np.isfinite(est.mean).all()
        assert est.mean.max() <= BOUND_FACTOR * 2000.0
    assert est.bound == BOUND_FACTOR * 2000.0
    w = est.grid.weights
    east_est, east_truth = float(np.sum((est.mean * w)[hotspot])), float(np.sum((snap.truth * w)[hotspot]))
    assert east_est == pytest.approx(east_truth, rel=0.05)


def test_default_max_value_is_the_forecast_pest_on_one_cell():
    """Analytic: a constant source of 8 over 3 model time units puts 24 units of pest on the
    field; on one cell of the 50 x 50 grid (0.02 x 0.02) that is 60 000; ten times it is the rule."""
    m = square_mission(nx=50, t_end=3.0, sources=[("position_m = [0.6, 0.55]", "8")])
    assert default_max_value(m) == pytest.approx(MAX_VALUE_FACTOR * 24.0 / 0.02**2, rel=1e-12)
    quiet = square_mission(nx=20, sources=[("position_m = [0.5, 0.5]", "0.0")])
    assert default_max_value(quiet) is None


def test_default_max_value_keeps_the_demos_readings_and_refuses_1e8():
    m = load_mission("missions/demo-field.toml")
    peak = max(float(s.values.max()) for s in truth_run(_demo(100.0)))  # the plume's first 100 s
    ceiling = default_max_value(m)
    assert 100.0 * peak < ceiling < 1e8
