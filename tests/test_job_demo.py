"""The demo job flown on the emulator, its application record checked against the emulator's
own spray log (emulator/sprays.csv: the world's true position and pump output at every model
step) and its tanks (emulator/tracks.csv: each tank's level, every second)."""

from __future__ import annotations

import csv
import json
import subprocess
import sys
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
    """The world's spray log as drone logs: PWM from the rate through the pump's linear range
    (1000-2000 us, the emulator's), the pump off (1000) one step after a row with no successor."""
    rows: dict[int, list[tuple[float, float, float, float]]] = defaultdict(list)
    cap = float(mission.vehicles.spray_max_rate)
    with open(path, newline="") as fh:
        for r in csv.DictReader(fh):
            pwm = 1000.0 + 1000.0 * float(r["rate_model"]) / cap
            rows[int(r["sysid"])].append((float(r["t_s"]), float(r["x_m"]), float(r["y_m"]), pwm))
    logs = []
    for sysid, samples in sorted(rows.items()):
        out: list[tuple[float, float, float, float]] = []
        for k, (t, x, y, pwm) in enumerate(samples):
            if out and t - out[-1][0] > dt_s * 1.5:  # the pump was off between
                out.append((out[-1][0] + dt_s, out[-1][1], out[-1][2], 1000.0))
            # each row is the spray over the step that ends at t: it starts one step earlier
            out.append((t - dt_s, x, y, pwm))
            if k == len(samples) - 1:
                out.append((t, x, y, 1000.0))
        a = np.array(sorted(set(out)), dtype=float)
        _, keep = np.unique(a[:, 0], return_index=True)
        a = a[keep]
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
def test_the_demo_jobs_record_is_the_emulators_truth(tmp_path):
    out = tmp_path / "demo"
    r = subprocess.run(
        [sys.executable, "-m", "cropduster", "demo", "--out", str(out)],
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert r.returncode == 0, r.stderr[-2000:]
    assert "application record (Demo insecticide 2.5 EC (tank mix), L)" in r.stdout  # the screen
    assert "mean / max rate (L/ha)" in r.stdout
    rec = json.loads((out / "record.json").read_text())
    mission = load_mission(DEMO)
    job = job_from_mission(mission)
    dt_s = mission.model.dt * mission.field.time_scale_s
    truth = build_as_applied(spray_logs(out / "emulator" / "sprays.csv", mission, dt_s), job)
    mapped = build_as_applied(read_run(out, job), job)
    used = tanks_used_l(out / "emulator" / "tracks.csv")
    assert rec["unit"] == "L" and rec["total_l"] > 20.0
    assert rec["total_l"] == pytest.approx(truth.total_l, rel=0.02)
    assert rec["total_l"] == pytest.approx(sum(used.values()), rel=0.02)
    for d in rec["drones"]:
        assert d["litres"] == pytest.approx(used[d["sysid"]], rel=0.02, abs=0.05), d
    cells = truth.grid.l_ha > 1.0
    assert cells.sum() > 500
    err = np.abs(mapped.grid.l_ha[cells] / truth.grid.l_ha[cells] - 1)
    assert (err < 0.05).mean() >= 0.95, (np.median(err), (err < 0.05).mean())
    # nothing outside the field, in the farmstead's zone or the pond's buffer: measured
    assert rec["outside_field_l"] == 0.0 and rec["no_spray_l"] == 0.0 and rec["off_map_l"] == 0.0
    assert rec["cells_over_label"] == 0 and rec["max_l_ha"] <= 400.0
    for name in ("record.html", "as-applied.geojson", "as-applied.shp", "TASKDATA/TASKDATA.XML"):
        assert (out / name).stat().st_size > 0, name
