"""The CVT's coarse sampling of a dense density (cropduster.estimator.sampling, EstimatorDensity): mass and
first moment kept exactly, and the goals it gives against the goals of the dense node weights."""

from __future__ import annotations

import math

import numpy as np
import pytest

from cropduster import coverage
from cropduster.config import load_mission
from cropduster.estimator.sampling import CoarseSampler
from cropduster.estimator.sources import EstimatorDensity
from cropduster.sensors import ReadingBatch

N = 128  # a 129^2 grid on the unit square, as the planner benchmark's
H = 1.0 / N
CENTRE, SIGMA = np.array([0.6, 0.45]), 0.08


def _nodes() -> np.ndarray:
    x = np.linspace(0.0, 1.0, N + 1)
    xx, yy = np.meshgrid(x, x)
    return np.column_stack([xx.ravel(), yy.ravel()])


def _bump(pts: np.ndarray) -> np.ndarray:
    return 50.0 * np.exp(-np.sum((pts - CENTRE) ** 2, axis=1) / (2 * SIGMA**2))


def _sampler(pts: np.ndarray, drones: int, levels: int = 2, per_cell: int = 64) -> CoarseSampler:
    return CoarseSampler(pts, H, levels, origin=(-H / 2, -H / 2), max_fraction=1.0 / (per_cell * drones))


def test_mass_and_first_moment_are_kept_exactly():
    pts = _nodes()
    w = np.random.default_rng(3).exponential(size=len(pts)) * _bump(pts)
    w[::7] = -1.0  # negative weights count as zero, as in the CVT
    cp, cw = _sampler(pts, 16).sample(w)
    wp = np.maximum(w, 0.0)
    assert len(cp) < len(pts) / 5
    assert cw.sum() == pytest.approx(wp.sum(), rel=1e-12)
    np.testing.assert_allclose(cw @ cp / cw.sum(), wp @ pts / wp.sum(), rtol=0, atol=1e-13)
    assert np.all(cw >= 0)


def test_zero_density_keeps_the_cells_at_their_points():
    pts = _nodes()
    cp, cw = _sampler(pts, 4).sample(np.zeros(len(pts)))
    assert np.all(cw == 0) and len(cp) == (N // 4 + 1) ** 2  # the coarsest cells, at their means
    assert cp.min() >= 0 and cp.max() <= 1


def test_no_coarse_point_carries_more_than_its_share():
    pts = _nodes()
    w = _bump(pts)
    s = _sampler(pts, 16)
    cp, cw = s.sample(w)
    heavy = np.flatnonzero(cw > s.max_fraction * w.sum())
    assert len(heavy) > 0  # near the peak: there, and only there, single nodes
    k = np.round(cp[heavy] / H).astype(int)
    node = k[:, 1] * (N + 1) + k[:, 0]
    np.testing.assert_allclose(cp[heavy], pts[node], atol=1e-12)
    np.testing.assert_array_equal(cw[heavy], w[node])


def test_one_drone_goal_is_the_bump_centre():
    pts = _nodes()
    w = _bump(pts)
    cp, cw = _sampler(pts, 1).sample(w)
    dense = coverage.lloyd(pts, w, [[0.2, 0.8]], max_iter=1, tol=0.0, cells=False).generators
    coarse = coverage.lloyd(cp, cw, [[0.2, 0.8]], max_iter=1, tol=0.0, cells=False).generators
    np.testing.assert_allclose(coarse, dense, atol=1e-12)  # the first moment is kept
    np.testing.assert_allclose(coarse[0], CENTRE, atol=1e-6)  # the analytic centroid


@pytest.mark.parametrize("drones", [4, 16])
def test_goals_match_the_dense_weights_within_a_coarse_cell(drones):
    """One Lloyd update from the same positions: only the coarse cells a Voronoi boundary cuts
    differ, each moving its mass by at most its diagonal; the goals agree within half the
    coarsest cell's diagonal. Lloyd to convergence then lands within the dense CVT's own
    spread (its energy, on the dense weights, within 1 % of the dense CVT's; measured 0.006 %
    and 0.16 %; one update 0.0018 and 0.011 against the tolerance 0.022)."""
    pts = _nodes()
    w = _bump(pts)
    levels = 2
    cp, cw = _sampler(pts, drones, levels).sample(w)
    start = np.random.default_rng(drones).uniform(0.3, 0.8, (drones, 2))
    tol = 0.5 * math.sqrt(2) * H * 2**levels
    one = [
        coverage.lloyd(p, q, start, max_iter=1, tol=0.0, cells=False).generators
        for p, q in ((pts, w), (cp, cw))
    ]
    assert np.max(np.hypot(*(one[0] - one[1]).T)) <= tol
    full = [coverage.lloyd(p, q, start, max_iter=500, cells=False) for p, q in ((pts, w), (cp, cw))]

    def energy(g):
        d = pts - g[coverage.nearest(pts, g)]
        return float(np.sum(w * (d**2).sum(axis=1)))

    assert energy(full[1].generators) <= 1.01 * energy(full[0].generators)
    assert np.max(np.hypot(*(full[0].generators - full[1].generators).T)) <= 2 * tol


def test_estimator_density_gives_the_cvt_the_same_mass_on_fewer_points(tmp_path):
    m = load_mission("missions/demo-field.toml", overrides=("control.estimator='model'",))
    dens = EstimatorDensity(m)
    ids = tuple(range(0, m.sensors.count, 4))  # registered sensors, at their positions
    xy = np.asarray(m.sensors.positions_m)[list(ids)]
    for k in range(1, 4):
        vals = 40.0 * np.exp(-np.sum((xy - [150, 40]) ** 2, axis=1) / 800.0)
        dens.update(2.0 * k, ReadingBatch(2.0 * k, ids, xy, vals))
    pts, w = dens.density()
    cp, cw = dens.coverage_density()
    assert w.sum() > 0 and len(cp) < len(pts)
    assert cw.sum() == pytest.approx(w.sum(), rel=1e-12)
    np.testing.assert_allclose(cw @ cp / cw.sum(), w @ pts / w.sum(), atol=1e-9)
