"""Refill rules on the demo field with one tender: the staggered threshold against "everyone when
empty", the same team, tank and station (cropduster.refills, docs/design.md#refills).

Prints a table (no assertions): per rule the final pest (the truth's amount and the sensors'
final/peak), litres sprayed, pest killed per litre, refills and queue seconds per drone.
Usage: python bench/refill.py [--tank-l 5] [--refill-s 20] [--station 60,12]
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

from cropduster.config import load_mission
from cropduster.simulation.closed_loop import SimOptions, simulate

ROOT = Path(__file__).resolve().parents[1]
RULES = {
    "staggered (refill_below 0.15)": ("vehicles.refill_below=0.15", "refill.stagger=true"),
    "threshold, not staggered": ("vehicles.refill_below=0.15", "refill.stagger=false"),
    "everyone when empty": ("vehicles.refill_below=0", "refill.stagger=false"),
}
LAWS = {
    "original (the demo's)": (),
    "proportional k=50": ("control.law='proportional'", "control.params={k=50.0}"),
}


def main() -> None:
    """Run every law x rule and print the table."""
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--mission", default=str(ROOT / "missions" / "demo-field.toml"))
    ap.add_argument("--tank-l", type=float, default=5.0, help="litres per tank (the demo's is 20)")
    ap.add_argument("--refill-s", type=float, default=20.0)
    ap.add_argument("--station", default="60,12", help="the one tender's x,y in metres")
    args = ap.parse_args()
    x, y = (float(v) for v in args.station.split(","))
    base = (
        f"vehicles.tank_l={args.tank_l}",
        f"refill.refill_s={args.refill_s}",
        f"refill.station_m=[{x}, {y}]",
        "refill.stations=1",
    )
    print(
        f"demo field, 4 drones, one tender at ({x:g}, {y:g}) m, {args.tank_l:g} L tanks, "
        f"{args.refill_s:g} s refill"
    )
    print(
        f"{'law':22} {'rule':30} {'pest':>7} {'f/peak':>7} {'litres':>7} {'kill/L':>7} "
        f"{'refills':>12} {'queue s':>22} {'wall':>5}"
    )
    for law, law_sets in LAWS.items():
        for rule, rule_sets in RULES.items():
            m = load_mission(args.mission, (*base, *law_sets, *rule_sets))
            t0 = time.perf_counter()
            r = simulate(m, SimOptions(frames=0, snapshot_times=()))
            kill_per_l = m.product.kill_per_l if m.product is not None else 1.0
            litres = float(r.sprayed.sum()) / kill_per_l
            per_l = float(r.killed.sum()) / litres if litres > 0 else 0.0  # model pest per litre
            queue = "/".join(f"{q:.0f}" for q in r.refill_queue_s)
            refills = "/".join(str(k) for k in r.refills)
            print(
                f"{law:22} {rule:30} {float(r.amount[-1]):7.3f} {r.final / r.peak:7.3f} {litres:7.1f} "
                f"{per_l:7.3f} {refills:>12} {queue:>22} {time.perf_counter() - t0:5.0f}"
            )


if __name__ == "__main__":
    main()
