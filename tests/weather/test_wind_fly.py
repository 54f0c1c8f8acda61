"""`cropduster fly` on the emulator in a 6 m/s westerly with a 5 m/s limit: the emulator's world
sets SITL's SIM_WIND_SPD / SIM_WIND_DIR from the mission, the vehicles' WIND reaches the planner
(decisions.jsonl: measured, 6 m/s from 270), and no pump runs: the emulator's world, which
sprays from each vehicle's own pump output, logs no spray, while the planner's law asked for it
(its wind_limit cuts)."""

from __future__ import annotations

import csv

import pytest

from tests.service_helpers import (
    decisions,
    fly_command,
    free_udp_port,
    run_planner,
    start_world,
    write_mission,
)


def test_fly_reads_the_teams_wind_and_holds_the_pumps_off_above_the_limit(tmp_path):
    mp = write_mission(tmp_path, t_end=60.0, at_end="land")
    text = mp.read_text().replace("[vehicles]\n", "[vehicles]\nmax_wind_m_s = 5.0\n", 1)
    mp.write_text(text + "\n[weather]\nwind_m_s = 6.0\nwind_from_deg = 270.0\n")
    port = free_udp_port()
    th = start_world(mp, tmp_path / "emu", port)
    try:
        r = run_planner(fly_command(mp, th, tmp_path / "run", port))
    finally:
        th.stop()
    assert r.returncode == 0, r.stderr[-2000:]
    lines = decisions(tmp_path / "run")
    measured = [d["wind"] for d in lines if d["wind"]["measured"]]
    assert len(measured) > len(lines) / 2  # the team's WIND, not the forecast, for most ticks
    assert all(w["wind_m_s"] == pytest.approx(6.0, abs=0.01) for w in measured)
    assert all(w["wind_from_deg"] == pytest.approx(270.0, abs=0.1) for w in measured)
    assert all(max(d["rates"]) == 0.0 for d in lines)
    cuts = [iv for d in lines for iv in d.get("interventions", ()) if iv["rule"] == "wind_limit"]
    assert cuts  # the law wanted to spray: the limit held it off
    with open(tmp_path / "emu" / "sprays.csv", newline="") as fh:
        assert list(csv.DictReader(fh)) == []  # no pump output ever flowed
