"""Drift in the truth world every run steps (TruthWorld): a still release's sink lands h u / v_s
downwind in the field model itself, what lands off the field or in a no-spray zone is booked per
target, and the ledger conserves mass (deposit + drift loss == sprayed)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from shapely.geometry import Point

from cropduster.config import load_mission
from cropduster.field import Spray
from cropduster.scenario import build_field_model
from cropduster.simulation.world import TruthWorld
from cropduster.weather import SETTLING_M_S
from cropduster.weather.truth import OFF_FIELD, ON_TARGET

ROOT = Path(__file__).resolve().parents[2]
DEMO = ROOT / "missions" / "demo-field.toml"
WEST_3 = ("weather.wind_m_s=3.0", "weather.wind_from_deg=270")


def _mission(*sets: str):
    return load_mission(DEMO, ["model.initial=5.0", *sets])


def test_a_still_release_kills_pest_h_u_over_vs_downwind_of_the_drone():
    m = _mission(*WEST_3)
    w = TruthWorld(m)
    drone = np.array([[60.0, 60.0]])
    offset = 4.0 * 3.0 / SETTLING_M_S["medium"]  # 12.6 m east
    for _ in range(5):
        w.step(drone, np.array([2.0]))
    # the same sink, placed by hand at the closed form's landing point, in a windless model
    ref = build_field_model(m)
    at = m.field.to_model(drone[0] + [offset, 0.0])
    for _ in range(5):
        ref.step(sprays=[Spray((float(at[0]), float(at[1])), 2.0, 10.0 / 200.0)])
    np.testing.assert_allclose(w.model.values, ref.values, rtol=0, atol=1e-12)
    assert w.drift.deposit[ON_TARGET] == pytest.approx(w.drift.sprayed)  # all of it on target


def test_calm_truth_is_the_windless_one():
    m = _mission()
    w = TruthWorld(m)
    ref = build_field_model(m)
    drone = np.array([[60.0, 60.0], [190.0, 20.0]])
    for _ in range(5):
        w.step(drone, np.array([2.0, 1.0]))
        ref.step(
            sprays=[
                Spray(tuple(m.field.to_model(p)), r, 0.05) for p, r in zip(drone, (2.0, 1.0), strict=True)
            ]
        )
    np.testing.assert_array_equal(w.model.values, ref.values)


def test_deposit_plus_drift_loss_is_what_was_sprayed_per_target():
    m = _mission(*WEST_3, "weather.turbulence=0.3")
    w = TruthWorld(m)
    zones = m.field.no_spray
    assert len(zones) == 2  # the farmstead and the pond's buffer
    rng = np.random.default_rng(5)
    xmin, ymin, xmax, ymax = m.field.polygon.bounds
    for _ in range(200):
        pos = rng.uniform([xmin - 20, ymin - 20], [xmax + 5, ymax + 5], (4, 2))
        w.step(pos, rng.uniform(0.0, 4.0, 4) * (rng.random(4) > 0.2))
    d = w.drift
    assert d.sprayed > 0
    assert set(d.deposit) == {ON_TARGET, OFF_FIELD, "no_spray[0]", "no_spray[1]"}
    assert sum(d.deposit.values()) == pytest.approx(d.sprayed, rel=1e-9)
    assert d.deposit[ON_TARGET] + sum(d.loss().values()) == pytest.approx(d.sprayed, rel=1e-9)
    assert all(v > 0 for v in d.deposit.values())  # every target got some in this scatter


def test_a_drone_on_the_east_edge_in_a_westerly_drifts_off_the_field():
    m = _mission(*WEST_3)
    w = TruthWorld(m)
    xmax = m.field.polygon.bounds[2]
    y = 30.0
    edge = max(x for x in np.linspace(0, xmax, 2001) if m.field.polygon.contains(Point(x, y)))
    # the deposit's disc (radius 10 m) centred 12.6 m downwind of a drone 2.6 m inside the edge:
    # centre 10 m past the edge, so exactly half of it lands off the field (a straight edge)
    offset = 4.0 * 3.0 / SETTLING_M_S["medium"]
    w.step(np.array([[edge - offset, y]]), np.array([1.0]))
    d = w.drift
    assert d.deposit[OFF_FIELD] / d.sprayed == pytest.approx(0.5, abs=0.02)
    calm = TruthWorld(_mission())
    calm.step(np.array([[edge - offset, y]]), np.array([1.0]))
    assert calm.drift.deposit[OFF_FIELD] == pytest.approx(0.0, abs=1e-12)  # the footprint is inside
