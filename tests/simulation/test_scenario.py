"""Mission -> field model: parameters, boundaries, sources (deposited amount = the integral of the
rate), and sensors landing where the mission says, in model units."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from cropduster.config import load_mission
from cropduster.field import Dirichlet, Neumann, Robin
from cropduster.scenario import build_field_model, build_grid, sensor_positions_model

MISSIONS = Path(__file__).resolve().parents[2] / "missions"
EX1 = MISSIONS / "paper-example-1.toml"
EX2 = MISSIONS / "paper-example-2.toml"
DEMO = MISSIONS / "demo-field.toml"
SMALL = ("model.nx=20", "model.ny=20")  # keep the runs cheap


def test_model_carries_the_mission_parameters():
    m = load_mission(EX1)
    fm = build_field_model(m)
    assert (fm.alpha, fm.beta, fm.diffusivity, fm.dt) == (0.7, 2.0, 0.01, 0.002)
    assert isinstance(fm.boundary, Neumann) and fm.boundary.flux == 0.0
    assert (fm.grid.nx, fm.grid.ny, fm.grid.width, fm.grid.height) == (60, 60, 1.0, 1.0)
    fm2 = build_field_model(load_mission(EX2))
    assert isinstance(fm2.boundary, Dirichlet) and fm2.boundary.value == 0.0 and fm2.beta == 1.7
    fm3 = build_field_model(load_mission(EX1, ("model.boundary={kind='robin', c1=0.5, c2=-2.0}",)))
    assert isinstance(fm3.boundary, Robin) and (fm3.boundary.c1, fm3.boundary.c2) == (0.5, -2.0)


@pytest.mark.parametrize("dt", [0.01, 0.005])
def test_deposit_matches_integral_of_rate_for_alpha_1(dt):
    # alpha = 1, homogeneous Neumann: d(amount)/dt = rate exactly, so amount(T) = int_0^T rate
    m = load_mission(EX1, (*SMALL, "model.alpha=1.0", f"model.dt={dt}"))
    fm = build_field_model(m)
    t_end = 0.5
    fm.advance(t_end)
    truth = 20.0 * (1.0 - math.exp(-t_end))
    # backward Euler takes the rate at the step's end: first-order error <= dt * max|rate'| * T / 2
    assert abs(fm.amount() - truth) <= 0.5 * dt * 20.0 * t_end * 1.01
    assert fm.amount() < truth  # rate decreasing: the right-point sum undershoots
    assert fm.t == pytest.approx(t_end)


def test_deposit_error_halves_with_dt():
    errs = []
    for dt in (0.01, 0.005, 0.0025):
        fm = build_field_model(load_mission(EX1, (*SMALL, "model.alpha=1.0", f"model.dt={dt}")))
        fm.advance(0.4)
        errs.append(abs(fm.amount() - 20.0 * (1.0 - math.exp(-0.4))))
    orders = np.log2(np.array(errs[:-1]) / np.array(errs[1:]))
    assert np.all((orders > 0.9) & (orders < 1.1)), orders


def test_sources_can_be_left_out_and_moving_sources_follow_their_path():
    m = load_mission(EX1, (*SMALL, "model.alpha=1.0"))
    fm = build_field_model(m, sources=False)
    fm.advance(0.1)
    assert fm.amount() == 0.0
    # a source moving across the demo field in metres/seconds deposits where the path says
    demo = load_mission(
        DEMO,
        (
            "model.nx=40",
            "model.ny=30",
            "model.alpha=1.0",
            "sources[0]={path=[[0.0, 40.0, 40.0], [10.0, 160.0, 40.0]], rate='5'}",
        ),
    )
    fm = build_field_model(demo)
    fm.step()  # first step: t = 0.002 model = 0.2 s -> the source is at 40 + 120 * 0.02 = 42.4 m
    j, i = np.unravel_index(np.argmax(fm.values), fm.values.shape)
    x_m, y_m = demo.field.to_metres([fm.grid.x[j, i], fm.grid.y[j, i]])
    assert abs(x_m - 42.4) <= demo.field.scale_m * fm.grid.hx and abs(y_m - 40.0) <= 200 * fm.grid.hy
    assert fm.amount() == pytest.approx(5.0 * fm.dt, rel=1e-9)


def test_sensors_land_on_the_paper_mesh_and_grid_nodes():
    m = load_mission(EX1, ("model.alpha=1.0",))
    pos = sensor_positions_model(m)
    k = np.arange(1, 30) / 30
    gx, gy = np.meshgrid(k, k)
    np.testing.assert_allclose(pos, np.column_stack([gx.ravel(), gy.ravel()]), atol=1e-15)
    fm = build_field_model(m)
    fm.advance(0.05)
    # nx = 60: sensor k/30 is node 2k, so the bilinear reading is exactly that node's value
    nodes = fm.values[2:59:2, 2:59:2].ravel()
    np.testing.assert_allclose(fm.sample(pos), nodes, rtol=1e-12, atol=1e-14)
    assert fm.sample(pos).sum() > 0


def test_demo_field_maps_to_model_units():
    m = load_mission(DEMO)
    g = build_grid(m)
    assert g.width == pytest.approx(m.field.width) and g.height == pytest.approx(m.field.height)
    pos = sensor_positions_model(m)
    assert pos.shape == (m.sensors.count, 2)
    assert np.all(pos >= 0) and np.all(pos[:, 0] <= g.width) and np.all(pos[:, 1] <= g.height)
    np.testing.assert_allclose(m.field.to_metres(pos), m.sensors.positions_m, atol=1e-9)
    # cells are nearly square (~3.4 m), as the mission's comment says
    assert g.hx * m.field.scale_m == pytest.approx(3.4, abs=0.1)
    assert g.hy * m.field.scale_m == pytest.approx(3.4, abs=0.1)
