"""How long the application record takes to build from a 600 s, 4-drone run (target <= 5 s).

Synthesises each drone's ``vehicle-<sysid>.tlog`` as a run directory holds it: GLOBAL_POSITION_INT
and SERVO_OUTPUT_RAW at ``--hz`` (20: the rate the ArduPilot link asks SERVO_OUTPUT_RAW at, both
messages at it; vehicle time), the planner's heartbeats, a lawnmower over its
quarter of the demo field at 6 m/s with the pump on along the lanes and off in the turns, climb
and descent. Then times ``make_record`` (read the tlogs, build the as-applied map, write the
GeoJSON, shapefile, TaskData, PNG, record.json and record.html), best of ``--repeat`` runs.

    python bench/record.py [--seconds 600] [--drones 4] [--hz 20] [--repeat 3] [--keep DIR]
"""

from __future__ import annotations

import argparse
import dataclasses
import tempfile
import time
from pathlib import Path

from cropduster.config import load_mission
from cropduster.record.calibration import FlowCalibration
from cropduster.record.job import Job, ProductInfo, job_from_mission
from cropduster.record.record import make_record
from cropduster.record.synthetic import polyline_flight, write_vehicle_tlog

MISSION = Path(__file__).resolve().parents[1] / "missions" / "demo-field.toml"
SPEED_M_S, LANE_M, PWM_ON, PWM_OFF = 6.0, 20.0, 1600, 1000
CALIBRATION = FlowCalibration((1100.0, 1400.0, 1700.0, 2000.0), (0.0, 1.2, 2.6, 4.0))


def lawnmower(x0: float, x1: float, y0: float, seconds: float) -> list[tuple[tuple[float, float], int]]:
    """Lanes east-west LANE_M apart from y0 northwards, sprayed; turns unsprayed; ~``seconds``."""
    legs: list[tuple[tuple[float, float], int]] = [((x0, y0), PWM_OFF)]
    y, east, flown = y0, True, 0.0
    while flown < seconds * SPEED_M_S:
        legs.append(((x1 if east else x0, y), PWM_ON))
        legs.append(((x1 if east else x0, y + LANE_M), PWM_OFF))
        flown += abs(x1 - x0) + LANE_M
        y, east = y + LANE_M, not east
        if y > 140.0:
            y = y0
    return legs


def synthesise(run: Path, job: Job, drones: int, seconds: float, hz: float = 20.0) -> int:
    """``drones`` tlogs in ``run``, samples at ``hz``; returns their total size in bytes."""
    width = 200.0 / drones
    size = 0
    for k in range(drones):
        x0, x1 = 5.0 + k * width, (k + 1) * width - 5.0
        legs = lawnmower(x0, x1, 10.0, seconds - 10.0)
        samples = polyline_flight(legs, (x0, 5.0), SPEED_M_S, rate_hz=hz)[: int(seconds * hz)]
        p = write_vehicle_tlog(run / f"vehicle-{k + 1}.tlog", k + 1, job.origin, samples)
        size += p.stat().st_size
    return size


def main() -> None:
    """Synthesise the run, time the record, print both."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=600.0)
    ap.add_argument("--drones", type=int, default=4)
    ap.add_argument("--hz", type=float, default=20.0, help="telemetry samples per vehicle second")
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--keep", type=Path, default=None, help="write the run and its record here")
    a = ap.parse_args()
    job = job_from_mission(load_mission(MISSION))
    job = dataclasses.replace(
        job,
        flow=dataclasses.replace(job.flow, calibration=CALIBRATION),
        product=ProductInfo("bench product", "EPA 0000-0", 20.0),
    )
    with tempfile.TemporaryDirectory() as tmp:
        run = a.keep or Path(tmp)
        run.mkdir(parents=True, exist_ok=True)
        size = synthesise(run, job, a.drones, a.seconds, a.hz)
        times = []
        for _ in range(a.repeat):
            t0 = time.perf_counter()
            rec = make_record(run, job, run)
            times.append(time.perf_counter() - t0)
    print(
        f"{a.drones} drones x {a.seconds:g} s at {a.hz:g} Hz ({size / 1e6:.1f} MB of tlogs): "
        f"{rec['total_l']:.3g} L on {rec['treated_area_ha']:.3g} ha, max {rec['max_l_ha']:.3g} L/ha"
    )
    print(
        f"record build: best {min(times):.2f} s, worst {max(times):.2f} s of {a.repeat} "
        f"(target <= 5 s): {'ok' if min(times) <= 5.0 else 'over'}"
    )


if __name__ == "__main__":
    main()
