"""The service's own tank count (cropduster.service.tick) when the planner ticks late: the pump
sprays on the mission clock, so a tick that comes late charges the mission time since the last
one, not one period. The truth is the analytic spend: pump fraction x vehicles.spray_max_rate x
elapsed mission seconds / field.time_scale_s."""

from __future__ import annotations

import math
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from cropduster.config import load_mission
from cropduster.service.tick import TeamTick

DEMO = Path(__file__).resolve().parents[1] / "missions" / "demo-field.toml"


class _Clock:
    """A mission clock the test sets by hand (MissionClock's now and at)."""

    def __init__(self) -> None:
        self.t = 0.0

    def now(self) -> float:
        return self.t

    def at(self, monotonic_s: float | None) -> float:
        return self.t if monotonic_s is not None else -math.inf


def _drone(i: int, full: float, fraction: float) -> SimpleNamespace:
    """A flying drone, its pump at `fraction`, as TeamTick.observe reads one."""
    state = SimpleNamespace(
        x_m=50.0, y_m=50.0, vx_m_s=0.0, vy_m_s=0.0, armed=True, last_telemetry_wall=1.0,
        spray_rate=fraction, system_id=i + 1, wind_m_s=None,
    )  # fmt: skip
    link = SimpleNamespace(state=state, event=lambda what: None)
    return SimpleNamespace(
        index=i, link=link, home_m=np.zeros(2), ready=True, payload=full, landed_since=None,
        tank_text=lambda: False,
    )  # fmt: skip


def test_a_late_tick_charges_the_tank_for_the_mission_time_the_pump_ran() -> None:
    m = load_mission(DEMO)
    period = float(m.model.dt) * float(m.field.time_scale_s)  # 0.2 s
    team = TeamTick(m, period, watchdog=None)  # type: ignore[arg-type]
    full, cap, ts = float(m.vehicles.payload), float(m.vehicles.spray_max_rate), float(m.field.time_scale_s)
    drones = [_drone(i, full, f) for i, f in enumerate((1.0, 0.5, 0.0, 0.25))]
    clock = _Clock()
    on_time = [k * period for k in range(5)]  # five ticks on time ...
    late = [on_time[-1] + 3.0, on_time[-1] + 3.0 + period]  # ... one 3 s behind, then on again
    for t in on_time + late:
        clock.t = t
        team.observe(t, [], drones, clock, set())  # type: ignore[arg-type]
    elapsed = late[-1]  # the first tick charges one period: the pump ran from t = -0.2 s
    for d in drones:
        want = full - d.link.state.spray_rate * cap * (elapsed + period) / ts
        assert d.payload == pytest.approx(want, rel=1e-12), d.index
