"""`replay` with a nonlinear pump: its lockstep links send the PWM the mission's flow calibration
gives each asked flow, its lockstep vehicles' pumps flow by the same table, and the record read
from replay's tlogs agrees with what each vehicle's tank gave.

Truth is the lockstep emulator vehicles themselves: their pump output's PWM and their tanks'
litres (sim/tank.py, by the table), never the record's own arithmetic."""

from __future__ import annotations

import asyncio
import re

import pytest

from cropduster.config import load_mission
from cropduster.record.at_end import record_at_end
from tests.job_helpers import DEMO
from tests.record.test_job_demo import hotspot_readings
from tests.record.test_record_pump_table import PAIRS

SPRAY_EVENT = re.compile(r"spray ([0-9.]+) \(DO_SET_SERVO 9 (\d+)\)")


def test_the_lockstep_pump_follows_the_table_and_the_record_agrees(tmp_path, monkeypatch):
    from cropduster.cli import replay as replay_cli

    teams = []
    original = replay_cli.LockstepTeam.__init__

    def keep(self, *a, **kw):
        original(self, *a, **kw)
        teams.append(self)

    monkeypatch.setattr(replay_cli.LockstepTeam, "__init__", keep)
    mission = load_mission(DEMO, ("control.start_s=10", f"vehicles.flow_calibration={PAIRS}"))
    cal = mission.sprayer.flow_calibration
    assert cal is not None and cal.pwm_us == tuple(float(p) for p, _ in PAIRS)
    readings = hotspot_readings(tmp_path / "readings.csv", mission, 60.0)
    out = tmp_path / "replay"
    asyncio.run(replay_cli.replay(mission, readings, out))
    team = teams[0]
    # every level the planner asked for went out as the table's PWM for that share of 6 L/min
    sent = [
        (float(m.group(1)), int(m.group(2)))
        for link in team.links
        for _, text in link.events
        if (m := SPRAY_EVENT.search(text))
    ]
    partial = [(r, pwm) for r, pwm in sent if 0.05 < r < 0.95]
    assert len(partial) > 5, sent  # the law's levels between off and full, where the table bends
    for rate, pwm in sent:
        assert abs(pwm - cal.pwm_for_level(rate, 1000.0)) <= 0.5, (rate, pwm)
    # ... far from the linear PWM at those levels, so a linear pump would read otherwise
    assert any(abs(pwm - (1000 + 1000 * r)) > 30 for r, pwm in partial), partial
    rec, line = record_at_end(out, mission)
    assert rec is not None, line
    used = {v.sysid: v.sprayed_l for v in team.vehicles}
    assert sum(used.values()) > 2.0
    # abs: one 0.2 s telemetry step at the full 6 L/min (a pump still on at the end) and the
    # record's 1e-4 L rounding
    for d in rec["drones"]:
        assert d["litres"] == pytest.approx(used[d["sysid"]], rel=0.02, abs=0.02 + 1e-4), (d, used)
    assert rec["outside_field_l"] == 0.0 and rec["no_spray_l"] == 0.0, rec["findings"]
