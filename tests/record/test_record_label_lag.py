"""The label holds while the planner lags: the demo job with a label its law asks far more than,
flown on the emulator by the planner service whose every controller step is slowed, so its
ticks fall behind the mission clock and each rate stays on longer than the tick it was capped
for. The as-applied map, read from the vehicles' own telemetry, must show no cell above the
label by more than the map's rounding (docs/reference.md, "Physical units": product.rate_l_ha).
"""

from __future__ import annotations

import asyncio
import json
import time

import pytest

from cropduster.config import load_mission
from cropduster.control import Controller
from cropduster.record.job import job_from_mission
from cropduster.record.record import make_record
from cropduster.sensors.ingest import parse_sensors
from cropduster.service import lifecycle
from cropduster.service.options import ServiceConfig
from cropduster_sim.emulator import EmulatorConfig, EmulatorThread
from cropduster_sim.testing import spray_drone
from cropduster_sim.world import emulator_config_for, world_factory
from tests.job_helpers import DEMO
from tests.service_helpers import free_udp_port

LABEL_L_HA = 60.0  # the demo's law asks up to 6 L/min on a 20 m disc: 3.2 L/ha a second hovering
SPEEDUP = 10.0
SLOW_S = 0.05  # wall seconds added to every controller step: 2.5 ticks' worth at this speedup
ROUNDING = 0.01  # the map's: a 0.2 s pump report's timing, 1 us of PWM, the disc on 0.5 m cells


def fly_lagging(tmp_path, monkeypatch, slow_s: float) -> tuple[dict, dict, list[dict]]:
    """The lagging demo job: (record.json, summary.json, decisions)."""
    mission = load_mission(
        DEMO,
        (f"product.rate_l_ha={LABEL_L_HA}", "run.t_end_s=150", "control.start_s=20"),
    )
    step = Controller.step

    def slow_step(self, t_s, obs):
        time.sleep(slow_s)  # in the tick's worker thread, as a heavy goal update would be
        return step(self, t_s, obs)

    monkeypatch.setattr(Controller, "step", slow_step)
    port = free_udp_port()
    emu = tmp_path / "emulator"
    cfg = emulator_config_for(
        mission, EmulatorConfig(base_port=0, speedup=SPEEDUP, boot_s=3.0, params=spray_drone(), log_dir=emu)
    )
    th = EmulatorThread(cfg, world_factory(mission, sensors_out=("127.0.0.1", port), log_dir=emu))
    th.start()
    out = tmp_path / "run"
    try:
        svc_cfg = ServiceConfig(
            mission=mission,
            vehicles=tuple(f"tcp:127.0.0.1:{p}" for _, p in th.addresses),
            out=out,
            sensors=parse_sensors(f"udp:127.0.0.1:{port}"),
            speedup=SPEEDUP,
            figures=False,
            guard=False,
        )
        asyncio.run(lifecycle.fly(svc_cfg))
    finally:
        th.stop()
    rec = make_record(out, job_from_mission(mission))
    summary = json.loads((out / "summary.json").read_text())
    rows = [json.loads(line) for line in (out / "decisions.jsonl").read_text().splitlines() if line]
    return rec, summary, rows


@pytest.mark.slow
def test_no_cell_passes_the_label_while_the_planner_lags(tmp_path, monkeypatch):
    rec, summary, rows = fly_lagging(tmp_path, monkeypatch, SLOW_S)
    # the planner did fall behind: its rates stayed on for many ticks' time
    assert summary["lag_s"]["p99"] > 20.0, summary["lag_s"]
    # the law asked for more than the label, and the guard cut it
    assert any(iv["rule"] == "label_rate" for r in rows for iv in r.get("interventions", []))
    # the pumps really sprayed (3.96-4.63 L measured on a slower 2-core machine with both workers
    # busy, over 5 L on a faster one): the label checks below are about litres that flowed
    assert rec["total_l"] > 2.0
    # the label held where the pumps really sprayed, to the map's rounding, and it was reached
    assert rec["max_l_ha"] <= LABEL_L_HA * (1 + ROUNDING), (rec["max_l_ha"], rec["findings"])
    # (the guard counts every disc at each node within its radius + the grid's half diagonal +
    # the map's rim + where the drone may have been: the fullest cell ends below the label)
    assert rec["max_l_ha"] > 0.6 * LABEL_L_HA
    cut = [w for v in summary["vehicles"] for _, w in v["events"] if w.startswith("label reached")]
    assert cut, "the pumps were never cut at the label between ticks"
