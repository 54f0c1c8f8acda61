"""Benchmark the closed loop on the paper's Example I: wall time per run and per step.

Prints a table (no assertions): uncontrolled, centralized CVT, distributed CVT, one-update
"centroid" goals and the lawnmower baseline (releasing the CVT run's pesticide per drone,
taken from that run). Usage: python bench/simulate.py [--dt 0.002]
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

from cropduster.config import load_mission
from cropduster.guidance.lawnmower import equal_pesticide
from cropduster.simulation.closed_loop import SimOptions, simulate

ROOT = Path(__file__).resolve().parents[1]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--mission", default=str(ROOT / "missions" / "paper-example-1.toml"))
    ap.add_argument("--dt", type=float, default=None, help="override model.dt")
    args = ap.parse_args()
    base = [f"model.dt={args.dt}"] if args.dt else []
    cases = [
        ("no control", [], SimOptions(control=False, frames=0, snapshot_times=())),
        ("CVT centralized", [], SimOptions(frames=0, snapshot_times=())),
        ("CVT distributed", ["control.coverage=distributed"], SimOptions(frames=0, snapshot_times=())),
        ("cell centroid goals", [], SimOptions(goal="centroid", frames=0, snapshot_times=())),
        ("lawnmower", None, SimOptions(frames=0, snapshot_times=())),
    ]
    print(
        f"{'case':22s} {'steps':>6s} {'wall s':>7s} {'ms/step':>8s} {'final/peak':>10s} "
        f"{'amount end':>10s} {'sprayed':>8s} {'killed':>7s} {'sensors read':>12s}"
    )
    cvt = None
    for name, sets, opts in cases:
        if sets is None:  # the lawnmower: same pesticide per drone as the centralized CVT run
            per = float(cvt.sprayed.sum()) / len(cvt.sprayed)
            m = equal_pesticide(load_mission(args.mission, overrides=base), per)
            print(
                f"  lawnmower: total {per!r} per drone, vehicles.spray_max_rate {m.vehicles.spray_max_rate!r}"
            )
        else:
            m = load_mission(args.mission, overrides=base + sets)
        t0 = time.perf_counter()
        r = simulate(m, opts)
        wall = time.perf_counter() - t0
        steps = round(m.t_end_model / m.model.dt)
        if name == "CVT centralized":
            cvt = r
        s = r.summary()
        print(
            f"{name:22s} {steps:6d} {wall:7.2f} {1e3 * wall / steps:8.3f} "
            f"{s['final_over_peak']:10.3f} {s['amount_final']:10.3f} "
            f"{s['sprayed_total']:8.2f} {s['killed_total']:7.2f} "
            f"{s['sensors_read_total']:12d}"
        )


if __name__ == "__main__":
    main()
