"""Refill rules on the demo field with one tender: the staggered threshold against "everyone when
empty", the same team, tank and station, over several sensor-noise seeds (cropduster.refills,
docs/design.md#refills).

Prints (no assertions) per law and rule the mean and standard deviation over the seeds of the
final pest (the truth's amount), litres sprayed, pest killed per litre, refills and seconds queued
per refill; then per law the paired differences seed by seed (staggered and the plain threshold
against "everyone when empty", staggered against the plain threshold: mean, spread, and on how
many seeds the rule left less pest), the figures docs/design.md#refills quotes.
Usage: python bench/refill.py [--seeds 5] [--tank-l 5] [--refill-s 20] [--station 60,12]
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

from cropduster.config import load_mission
from cropduster.simulation.closed_loop import SimOptions, simulate

ROOT = Path(__file__).resolve().parents[1]
EMPTY, STAGGERED, THRESHOLD = "everyone when empty", "staggered (0.15, early 0.30 vs queue)", "threshold 0.15"
RULES = {
    STAGGERED: ("vehicles.refill_below=0.15", "refill.stagger=true"),
    THRESHOLD: ("vehicles.refill_below=0.15", "refill.stagger=false"),
    EMPTY: ("vehicles.refill_below=0", "refill.stagger=false"),
}
PAIRS = ((STAGGERED, EMPTY), (THRESHOLD, EMPTY), (STAGGERED, THRESHOLD))  # rule - reference
LAWS = {
    "original": (),
    "proportional": ("control.law='proportional'", "control.params={k=50.0}"),
}


def run_one(mission: str, sets: tuple[str, ...], seed: int) -> dict[str, float]:
    """One simulate run: final pest, litres, kill per litre, refills and queue seconds (team)."""
    m = load_mission(mission, (*sets, f"run.seed={seed}"))
    r = simulate(m, SimOptions(frames=0, snapshot_times=(), seed=seed))
    kill_per_l = m.product.kill_per_l if m.product is not None else 1.0
    litres = float(r.sprayed.sum()) / kill_per_l
    refills = int(np.sum(r.refills))
    return {
        "pest": float(r.amount[-1]),
        "litres": litres,
        "kill_per_l": float(r.killed.sum()) / litres if litres > 0 else 0.0,
        "refills": float(refills),
        "queue_per_refill_s": float(np.sum(r.refill_queue_s)) / refills if refills else 0.0,
    }


def main() -> None:
    """Run every law x rule x seed and print the tables."""
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--mission", default=str(ROOT / "missions" / "demo-field.toml"))
    ap.add_argument("--seeds", type=int, default=5, help="sensor-noise seeds 1..N")
    ap.add_argument("--tank-l", type=float, default=5.0, help="litres per tank (the demo's is 20)")
    ap.add_argument("--refill-s", type=float, default=20.0)
    ap.add_argument("--station", default="60,12", help="the one tender's x,y in metres")
    ap.add_argument("--law", choices=[*LAWS, "all"], default="all")
    args = ap.parse_args()
    x, y = (float(v) for v in args.station.split(","))
    base = (
        f"vehicles.tank_l={args.tank_l}",
        f"refill.refill_s={args.refill_s}",
        f"refill.station_m=[{x}, {y}]",
        "refill.stations=1",
    )
    seeds = list(range(1, args.seeds + 1))
    print(
        f"demo field, 4 drones, one tender at ({x:g}, {y:g}) m, {args.tank_l:g} L tanks, "
        f"{args.refill_s:g} s refill, seeds {seeds[0]}..{seeds[-1]}: mean ± sd over the seeds"
    )
    keys = ("pest", "litres", "kill_per_l", "refills", "queue_per_refill_s")
    print(f"{'law':13} {'rule':30} " + " ".join(f"{k:>17}" for k in keys) + f" {'wall s':>7}")
    laws = LAWS if args.law == "all" else {args.law: LAWS[args.law]}
    for law, law_sets in laws.items():
        got: dict[str, list[dict[str, float]]] = {}
        for rule, rule_sets in RULES.items():
            t0 = time.perf_counter()
            got[rule] = [run_one(args.mission, (*base, *law_sets, *rule_sets), s) for s in seeds]
            cells = []
            for k in keys:
                v = np.array([g[k] for g in got[rule]])
                cells.append(f"{v.mean():9.3f} ± {v.std(ddof=1) if len(v) > 1 else 0.0:5.3f}")
            wall = (time.perf_counter() - t0) / len(seeds)
            print(f"{law:13} {rule:30} " + " ".join(f"{c:>17}" for c in cells) + f" {wall:7.1f}")
        for rule, other in PAIRS:
            ref = np.array([g["pest"] for g in got[other]])
            ref_l = np.array([g["litres"] for g in got[other]])
            d = np.array([g["pest"] for g in got[rule]]) - ref
            dl = np.array([g["litres"] for g in got[rule]]) - ref_l
            sd = d.std(ddof=1) if len(d) > 1 else 0.0
            print(
                f"  {law}: {rule} - {other}: final pest {d.mean():+.4f} ± {sd:.4f} "
                f"(min {d.min():+.4f}, max {d.max():+.4f}; lower on {int(np.sum(d < 0))}/{len(d)} "
                f"seeds), litres {dl.mean():+.2f} (min {dl.min():+.2f}, max {dl.max():+.2f})"
            )


if __name__ == "__main__":
    main()
