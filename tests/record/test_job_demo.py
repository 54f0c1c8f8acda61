"""The demo job flown on the emulator, its application record checked against the emulator's
own spray log (emulator/sprays.csv: the world's true position and pump output at every model
step) and its tanks (emulator/tracks.csv: each tank's level, every second)."""

from __future__ import annotations

import csv
import dataclasses
import json
from collections import defaultdict
from pathlib import Path

import numpy as np
import pytest

from cropduster.config import load_mission
from cropduster.record.as_applied import build_as_applied
from cropduster.record.flightlog import DroneLog
from cropduster.record.job import job_from_mission
from cropduster.record.record import read_run
from tests.job_helpers import DEMO


def spray_logs(path: Path, mission, dt_s: float) -> list[DroneLog]:
    """The world's spray log as drone logs, each row as the world sprayed it: its step's litres
    (the rate over dt_s, PWM through the pump's linear range 1000-2000 us, the emulator's) in a
    disc at the row's position (where those litres' centroid was, sim/world.py), the drone held
    there over the step ending at the row's time and the pump off as it moves on."""
    rows: dict[int, list[tuple[float, float, float, float]]] = defaultdict(list)
    cap = float(mission.vehicles.spray_max_rate)
    with open(path, newline="") as fh:
        for r in csv.DictReader(fh):
            pwm = 1000.0 + 1000.0 * float(r["rate_model"]) / cap
            rows[int(r["sysid"])].append((float(r["t_s"]), float(r["x_m"]), float(r["y_m"]), pwm))
    logs = []
    move_s = 1e-6  # the hop to the next row's position, pump off (1e-6 s of each step's litres lost)
    for sysid, samples in sorted(rows.items()):
        out = [s for t, x, y, pwm in samples for s in ((t - dt_s, x, y, pwm), (t - move_s, x, y, 1000.0))]
        a = np.array(out, dtype=float)
        a = a[np.argsort(a[:, 0], kind="stable")]
        logs.append(DroneLog.from_local(sysid, mission.field.origin, a[:, 0], a[:, 1:3], a[:, 3]))
    return logs


def tanks_used_l(path: Path) -> dict[int, float]:
    """Litres each tank lost (the sum of its level's falls; refills are rises)."""
    levels: dict[int, list[float]] = defaultdict(list)
    with open(path, newline="") as fh:
        for r in csv.DictReader(fh):
            levels[int(r["sysid"])].append(float(r["tank_l"]))
    return {s: float(-np.minimum(np.diff(v), 0.0).sum()) for s, v in levels.items()}


@pytest.mark.slow
def test_the_demo_jobs_record_is_the_emulators_truth(demo_run):
    out, r = demo_run
    assert r.returncode == 0, r.stderr[-2000:]
    assert "application record (Demo insecticide 2.5 EC (tank mix), L)" in r.stdout  # the screen
    assert "mean / max rate (L/ha)" in r.stdout
    rec = json.loads((out / "record.json").read_text())
    mission = load_mission(DEMO)
    job = job_from_mission(mission)
    dt_s = mission.model.dt * mission.field.time_scale_s
    # the world's log holds what flowed (nothing from a dry tank), so no tank to count it against
    truth_job = dataclasses.replace(job, tank_l=None)
    truth = build_as_applied(spray_logs(out / "emulator" / "sprays.csv", mission, dt_s), truth_job)
    logs = read_run(out, job)
    mapped = build_as_applied(logs, job)
    used = tanks_used_l(out / "emulator" / "tracks.csv")
    # each tlog ends with its pump reported off: the stop's pump-off and the litres before it
    assert all(log.pump_pwm[-1] <= 1000 for log in logs), [(log.sysid, log.pump_pwm[-3:]) for log in logs]
    assert rec["unit"] == "L" and rec["total_l"] > 20.0
    assert rec["total_l"] == pytest.approx(truth.total_l, rel=0.02)
    assert rec["total_l"] == pytest.approx(sum(used.values()), rel=0.02)
    for d in rec["drones"]:
        assert d["litres"] == pytest.approx(used[d["sysid"]], rel=0.02, abs=0.05), d
    cells = truth.grid.l_ha > 1.0
    assert cells.sum() > 500
    err = np.abs(mapped.grid.l_ha[cells] / truth.grid.l_ha[cells] - 1)
    # the world sprays the litres its tanks gave, each step's at their centroid, and the record
    # takes each 20 Hz pump report's level from the previous report on, as the emulator's pump
    # runs, along the 20 Hz track (sim/world.py, cropduster/record/as_applied.py). Measured on
    # default runs with the pump no longer turned on and off tick by tick at the label: 99.87 %
    # of 3723 cells within 5 %, worst 9.6 %, median 0.012 %; the misses are 1-2.3 L/ha cells at
    # the rim of the swaths along the field's east edge, 0.08-0.14 L/ha short
    assert np.median(err) < 0.001 and (err < 0.05).mean() >= 0.975 and err.max() < 0.4, (
        np.median(err),
        (err < 0.05).mean(),
        err.max(),
    )
    # nothing in the farmstead's zone or the pond's buffer, nothing off the map, and not a trace
    # outside the field, in the record nor in the emulator's own log: the gate judges each disc
    # grown by its lead (max_speed x (tick + the pump's latency) + the map's 1 m rim), so a disc
    # whose rim nears the edge at a tick is off before the drone's motion and the map's rounding
    # carry it over (SprayGate.for_vehicles)
    assert rec["no_spray_l"] == 0.0 and rec["off_map_l"] == 0.0 and rec["unplaced_l"] == 0.0
    assert truth.outside_field_l == 0.0
    assert rec["outside_field_l"] == 0.0
    # the label: every cell over it is counted and named (the guard holds it on what the pumps
    # gave, also while the planner lags: tests/record/test_record_label_lag.py)
    over = int((mapped.grid.l_ha > 400.0).sum())
    assert rec["cells_over_label"] == over
    assert (over == 0) == (not any("above the label" in f for f in rec["findings"]))
    for name in ("record.html", "as-applied.geojson", "as-applied.shp", "TASKDATA/TASKDATA.XML"):
        assert (out / name).stat().st_size > 0, name


def hotspot_readings(path: Path, mission, seconds: float) -> Path:
    """Every sensor of the mission every 2 s: a Gaussian hotspot at the demo's source."""
    with open(path, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["sensor", "t", "x_m", "y_m", "value"])
        for t in np.arange(0.0, seconds + 1e-9, 2.0):
            for i, (x, y) in enumerate(mission.sensors.positions_m):
                v = 30.0 * np.exp(-((x - 150.0) ** 2 + (y - 40.0) ** 2) / (2 * 25.0**2))
                w.writerow([i, f"{t:.1f}", f"{x:.2f}", f"{y:.2f}", f"{v:.4f}"])
    return path


@pytest.mark.slow
def test_replay_writes_the_record_of_its_vehicles(tmp_path, monkeypatch):
    """replay logs its lockstep vehicles' telemetry, and the record's litres are what each
    vehicle's tank gave (within 2 %), not a trace outside the field or in its no-spray zones."""
    import asyncio

    from cropduster.cli import replay as replay_cli

    teams = []
    original = replay_cli.LockstepTeam.__init__

    def keep(self, *a, **kw):
        original(self, *a, **kw)
        teams.append(self)

    monkeypatch.setattr(replay_cli.LockstepTeam, "__init__", keep)
    mission = load_mission(DEMO, ("control.start_s=10",))
    readings = hotspot_readings(tmp_path / "readings.csv", mission, 60.0)
    out = tmp_path / "replay"
    asyncio.run(replay_cli.replay(mission, readings, out))
    from cropduster.record.at_end import record_at_end

    rec, line = record_at_end(out, mission)
    assert rec is not None, line
    used = {v.sysid: v.sprayed_l for v in teams[0].vehicles}
    assert sum(used.values()) > 3.0
    # abs: one 0.2 s telemetry step at the full 6 L/min (0.02 L: a pump still on at the end was
    # logged on one advance after its tank began to flow) and record.json's 1e-4 L rounding
    for d in rec["drones"]:
        assert d["litres"] == pytest.approx(used[d["sysid"]], rel=0.02, abs=0.02 + 1e-4), (d, used)
    # none: the gate's lead keeps each disc and the map's rim off the edge and the zones
    assert rec["outside_field_l"] == 0.0 and rec["no_spray_l"] == 0.0, rec["findings"]
