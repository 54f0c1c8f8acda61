"""`simulate`'s summary.json reports the drift loss as the application record does: what the
truth's ledger booked per target, in model amounts and (with a product) litres, and mass is
conserved: what landed on target plus the drift loss is what the drones sprayed, counted
independently by the simulation from the commanded rates."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from cropduster.config import load_mission
from cropduster.simulation.runner import run_simulation

DEMO = Path(__file__).resolve().parents[2] / "missions" / "demo-field.toml"
SHORT = ["run.t_end_s=120.0", 'run.outputs=["summary.json"]']


def _run(tmp_path: Path, *overrides: str) -> dict:
    m = load_mission(DEMO, [*SHORT, *overrides])
    run_simulation(m, tmp_path, progress=False)
    return json.loads((tmp_path / "summary.json").read_text())


def test_simulates_drift_loss_in_litres_and_mass_is_conserved(tmp_path):
    wind = ["weather.wind_m_s=4.0", "weather.wind_from_deg=270", "weather.compensate=false"]
    s = _run(tmp_path / "wind", *wind)
    d = s["drift"]
    assert s["sprayed_total"] > 0
    assert d["sprayed"] == pytest.approx(s["sprayed_total"], rel=1e-9)  # every release booked
    loss = d["off_field"] + sum(d["no_spray"])
    assert d["on_target"] + loss == pytest.approx(d["sprayed"], rel=1e-12)  # deposit + loss = sprayed
    assert d["off_field"] > 0  # uncompensated, 4 m/s carries the spray metres east: some leaves the field
    kill = load_mission(DEMO).product.kill_per_l
    assert d["sprayed_l"] == pytest.approx(d["sprayed"] / kill)
    assert d["outside_field_l"] == pytest.approx(d["off_field"] / kill)
    assert d["no_spray_l"] == pytest.approx(sum(d["no_spray"]) / kill)
    assert d["no_spray_zones_l"] == pytest.approx([z / kill for z in d["no_spray"]])
    assert d["on_target_l"] + d["outside_field_l"] + d["no_spray_l"] == pytest.approx(d["sprayed_l"])
    calm = _run(tmp_path / "calm")["drift"]
    assert calm["on_target"] + calm["off_field"] + sum(calm["no_spray"]) == pytest.approx(calm["sprayed"])
    assert calm["off_field"] + sum(calm["no_spray"]) < loss / 5  # the wind, not the footprint, lost it
