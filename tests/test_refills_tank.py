"""The service's own tank count (cropduster.service.tick) when the planner ticks late: the pump
sprays on the mission clock, so a tick that comes late charges the mission time since the last
one, not one period. The truth is the analytic spend: pump fraction x vehicles.spray_max_rate x
elapsed mission seconds / field.time_scale_s."""

from __future__ import annotations

import math
from pathlib import Path
from types import SimpleNamespace
from typing import Any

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


def _drone(i: int, full: float, fraction: float) -> Any:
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


def test_a_lagging_planner_counts_a_refill_by_the_mission_clock_not_by_its_catching_up_ticks() -> None:
    """Landed at its station, a tank is full after refill_s + REFILL_MARGIN_S of the mission
    clock (the crew's time). A planner behind its clock runs its ticks back to back: 130 s of
    ticks in 60 s of clock must not count the 120 s refill done."""
    from cropduster.service.tick import REFILL_MARGIN_S

    m = load_mission(DEMO)
    period = float(m.model.dt) * float(m.field.time_scale_s)
    team = TeamTick(m, period, watchdog=None)  # type: ignore[arg-type]
    full, due = float(m.vehicles.payload), float(m.vehicles.refill_s) + REFILL_MARGIN_S
    d = _drone(0, full, 0.0)
    d.payload = 0.5 * full
    d.link.state.armed = False  # landed and disarmed ...
    d.link.state.x_m, d.link.state.y_m = (float(v) for v in m.vehicles.initial_m[0])  # ... at its home
    clock = _Clock()
    for k in range(651):  # ticks 0 .. 130 s while the clock runs 0 .. 60 s
        clock.t = 60.0 * k / 650
        team.observe(k * period, [], [d], clock, set())  # type: ignore[arg-type]
    assert d.payload == 0.5 * full, "counted full on the ticks' time"
    clock.t = due - 0.1
    team.observe(130.2, [], [d], clock, set())  # type: ignore[arg-type]
    assert d.payload == 0.5 * full
    clock.t = due + 0.1
    team.observe(130.4, [], [d], clock, set())  # type: ignore[arg-type]
    assert d.payload == full


def test_the_crew_is_asked_once_per_refill_and_the_confirming_tick_asks_nothing() -> None:
    """`fly --refill-confirm`: one prompt when the drone lands at its station, one confirmation
    when the crew's Enter arrives, and no second prompt in the tick that fills the tank (on
    SITL a second prompt right after the confirmation was answered as a second refill)."""
    import os
    import time

    from cropduster.service.crew_confirm import CrewConfirm

    m = load_mission(DEMO)
    period = float(m.model.dt) * float(m.field.time_scale_s)
    rd, wr = os.pipe()
    said: list[str] = []
    crew = CrewConfirm(os.fdopen(rd), say=said.append)
    team = TeamTick(m, period, watchdog=None, confirm=crew)  # type: ignore[arg-type]
    full = float(m.vehicles.payload)
    d = _drone(0, full, 0.0)
    d.payload = 0.5 * full
    d.link.state.armed = False  # landed and disarmed at its station (its home)
    d.link.state.x_m, d.link.state.y_m = (float(v) for v in m.vehicles.initial_m[0])
    clock = _Clock()
    team.observe(0.0, [], [d], clock, set())  # type: ignore[arg-type]
    assert [s for s in said if "is at the refill station" in s] and d.payload == 0.5 * full, said
    os.write(wr, b"\n")
    end, k = time.monotonic() + 5.0, 0
    while d.payload < full and time.monotonic() < end:  # ticks until the reader thread has the line
        k += 1
        clock.t = k * period
        team.observe(k * period, [], [d], clock, set())  # type: ignore[arg-type]
        time.sleep(0.01)
    for j in range(k + 1, k + 4):  # and a few more, the tank full
        clock.t = j * period
        team.observe(j * period, [], [d], clock, set())  # type: ignore[arg-type]
    os.close(wr)
    assert d.payload == full
    assert sum("is at the refill station" in s for s in said) == 1, said
    assert sum("refill confirmed by the crew" in s for s in said) == 1, said
