"""The spray gate's lead for real drones and the label counted from what the pumps gave.

The lead: a pump commanded at a tick runs until the next command reaches it, so the footprint
is judged grown by max_speed x (tick + PUMP_LATENCY_S) + LABEL_RIM_M. The measured label: each
pump's level for the time it held is laid as the disc's density on the nodes it reaches, and a
pump at the label is turned down to what fits its horizon beside the other pumps' horizons.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from shapely.geometry import box

from cropduster.config import load_mission
from cropduster.dose_guard import DoseGuard
from cropduster.field import Grid
from cropduster.safety import LABEL_RIM_M, PUMP_LATENCY_S, Geofence, SprayGate
from cropduster.service.drone import Drone
from cropduster.service.label import LabelWatch
from cropduster.service.lifecycle import Service
from cropduster.service.options import ServiceConfig
from tests.job_helpers import DEMO
from tests.service_helpers import FakeLink


def test_the_gate_judges_a_real_drones_footprint_grown_by_its_lead():
    assert (PUMP_LATENCY_S, LABEL_RIM_M) == (0.3, 1.0)
    zone = box(90.0, 100.0, 110.0, 120.0)
    plain = SprayGate(Geofence(box(0, 0, 200, 150), no_spray=(zone,)), 10.0)
    gate = SprayGate.for_vehicles(plain, 6.0, 0.2)
    assert gate.lead_m == pytest.approx(6.0 * (0.2 + 0.3) + 1.0)  # 4 m: the demo's
    pts = np.array(
        [
            [200 - 14.05, 50.0],  # the disc + lead 14 m: clear of the east edge
            [200 - 13.95, 50.0],  # 5 cm short
            [200 - 10.05, 50.0],  # clear without the lead only
            [100.0, 100 - 14.05],  # clear of the zone by the disc + lead
            [100.0, 100 - 13.95],
        ]
    )
    pay = np.ones(len(pts))
    assert gate.reasons(pts, pay) == ["", "footprint_off_field", "footprint_off_field", "", "no_spray_zone"]
    assert plain.reasons(pts, pay) == ["", "", "", "", ""]


def test_a_measured_hover_lays_the_discs_density_on_the_nodes_it_reaches():
    grid = Grid(40, 40)  # h = 0.025 on the unit square
    r, reach_rim = 0.1, 0.02
    guard = DoseGuard(grid, 1e9, r, cap=True, rim_model=reach_rim)
    guard.measure(0.005)
    rate, dt = 3.0, 0.004
    guard.record_measured(np.array([0.5, 0.5]), np.array([0.5, 0.5]), rate, dt)
    # independent truth: every node within r + half the diagonal + the rim holds rate dt / (pi r^2)
    counted = r + math.hypot(0.025, 0.025) / 2 + reach_rim
    xs = np.arange(41) * 0.025
    d = np.hypot(*np.meshgrid(xs - 0.5, xs - 0.5))
    expect = np.where(d <= counted, rate * dt / (math.pi * r * r), 0.0)
    np.testing.assert_allclose(guard.dose, expect, rtol=1e-12)
    # a track is counted half its length (and the slack) wider around its midpoint
    guard.dose[:] = 0.0
    guard.record_measured(np.array([0.4, 0.5]), np.array([0.6, 0.5]), rate, dt, slack=0.01)
    wide = np.where(d <= counted + 0.1 + 0.01, rate * dt / (math.pi * r * r), 0.0)
    np.testing.assert_allclose(guard.dose, wide, rtol=1e-12)


def _drone(i: int, x: float, y: float, level: float) -> Drone:
    link = FakeLink(i + 1)
    link.state.x_m, link.state.y_m, link.state.spray_rate = x, y, level
    d = Drone(i, link, np.array([x, y]), 4.0, 8.0)
    d.ready, d.want_rate = True, level
    return d


class _Clock:
    """A mission clock held at 100 s."""

    def now(self) -> float:
        return 100.0


def test_a_pump_at_the_label_is_turned_down_to_what_fits_beside_the_others(tmp_path):
    mission = load_mission(DEMO)
    cfg = ServiceConfig(mission=mission, vehicles=("a", "b", "c", "d"), out=tmp_path / "run")
    svc = Service(cfg, links=[FakeLink(k + 1) for k in range(4)], clock=_Clock())  # type: ignore[arg-type]
    svc.run.close()
    ctrl, watch = svc.ctrl, svc.watchdog  # the service's watch: real drones' gate, the measured label
    v = mission.vehicles
    assert watch.gate is ctrl.safety.gate and watch.min_alt_m == float(v.min_spray_alt_m)
    assert watch.gate.lead_m == pytest.approx(float(v.max_speed_m_s) * (ctrl.period_s + PUMP_LATENCY_S) + 1.0)
    label = watch.label
    assert isinstance(label, LabelWatch) and ctrl.safety.dose is label.dose and label.dose.measured
    dose = label.dose
    a, b = _drone(0, 100.0, 75.0, 1.0), _drone(1, 100.0, 75.0, 1.0)
    # one full pump's horizon, by hand: max_rate x horizon / time_scale over the disc's area
    horizon = label.horizon_s
    assert horizon == pytest.approx(PUMP_LATENCY_S)  # no checks yet, no command timed
    r_model = float(mission.vehicles.footprint_radius_m) / float(mission.field.scale_m)
    unit = float(mission.vehicles.spray_max_rate) * horizon / 100.0 / (math.pi * r_model**2)
    dose.dose[:] = dose.max_dose - 1.5 * unit  # room for one and a half pumps' horizons
    assert label.most(a) == pytest.approx(1.0)  # the first fits whole (capped at full)
    assert label.most(b) == pytest.approx(0.5)  # the second has what the first left
    watch.check(b)  # the watch turns it down to that, never rounded up past it
    assert b.want_rate == pytest.approx(0.5)
    assert any(w.startswith("label reached") and "pump at 0.50" in w for _, w in b.link.events)
    assert label.most(a) == pytest.approx(0.5)  # b still runs at 1.0 until acknowledged lower
