"""Refill rules on the demo field with one tender at the same litres: a rule (default the
staggered one) against "everyone when empty", the same team, tank and station, seed by seed over
the sensor noise (cropduster.refills, docs/design.md#refills).

The design: a rule that sprays more litres leaves less pest for that alone, so each seed runs
both rules at the law's own gain k, then scales down the k (a crew's dose knob; both laws here
are linear in it) of the one that sprayed more, by a safeguarded secant in log k / log litres,
until its litres are within --tol of the other's, and compares the final pest (the truth's
amount) at those litres. Down, because fewer litres are always reachable and more may not be
(a linear law's litres are capped by the trips that fit in the run). A seed where no gain within
--max-runs matches is printed with a * and left out of the count. Prints per seed and law: each
rule's gain factor, litres and pest; then the paired differences (mean ± sd, min, max) and on
how many seeds each rule left less pest.
`--native` prints instead every rule at the law's own gain (litres differ), as mean ± sd.
Usage: python bench/refill.py [--seeds 5] [--jobs 2] [--law original] [--rule staggered]
       [--scale auto|rule] [--tank-l 5] [--refill-s 20] [--station 60,12] [--tol 0.01] [--native]
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

from cropduster.config import load_mission
from cropduster.simulation.closed_loop import SimOptions, simulate

ROOT = Path(__file__).resolve().parents[1]
EMPTY, STAGGERED, THRESHOLD = "everyone when empty", "staggered", "threshold 0.15"
RULES = {
    STAGGERED: ("vehicles.refill_below=0.15", "refill.stagger=true"),
    THRESHOLD: ("vehicles.refill_below=0.15", "refill.stagger=false"),
    EMPTY: ("vehicles.refill_below=0", "refill.stagger=false"),
}
NATIVE_PAIRS = ((STAGGERED, EMPTY), (THRESHOLD, EMPTY), (STAGGERED, THRESHOLD))  # rule - reference
LAWS = {"original": 0.5, "proportional": 50.0}  # each law's gain k: the demo's, and a linear law's
KEYS = ("pest", "litres", "kill_per_l", "refills", "queue_per_refill_s")


def law_sets(law: str, k: float) -> tuple[str, ...]:
    """The overrides that fly `law` at gain k."""
    return (f"control.law='{law}'", f"control.params={{k={k!r}}}")


def run_one(mission: str, sets: tuple[str, ...], seed: int) -> dict[str, float]:
    """One simulate run: final pest, litres, kill per litre, refills and queue seconds (team)."""
    t0 = time.perf_counter()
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
        "wall_s": time.perf_counter() - t0,
    }


def _next_gain(points: list[tuple[float, dict[str, float]]], target: float) -> float:
    """The next gain factor to try: the secant in log k / log litres through the tightest
    bracket of the target (its log middle when the secant leaves the bracket's inner 80 %), or
    without a bracket through the two points nearest it (slope 1 from one), at most x4 a step."""
    lg = [(math.log(k), math.log(max(g["litres"], 1e-9))) for k, g in points]
    t = math.log(target)
    lo = [p for p in lg if p[1] < t]
    hi = [p for p in lg if p[1] > t]
    if lo and hi:
        a, b = max(lo, key=lambda p: p[1]), min(hi, key=lambda p: p[1])
        guess = a[0] + (t - a[1]) * (b[0] - a[0]) / (b[1] - a[1])
        k1, k2 = sorted((a[0], b[0]))
        if not k1 + 0.1 * (k2 - k1) <= guess <= k2 - 0.1 * (k2 - k1):
            guess = 0.5 * (a[0] + b[0])
        tried = [p[0] for p in lg]
        while any(abs(guess - k) < 2e-3 for k in tried) and abs(guess - b[0]) > 2e-3:
            guess = 0.5 * (guess + b[0])  # litres not monotone here: a gain not yet flown
        return math.exp(guess)
    near = sorted(lg, key=lambda p: abs(p[1] - t))
    slope = 1.0
    if len(near) > 1 and near[0][0] != near[1][0]:
        slope = (near[0][1] - near[1][1]) / (near[0][0] - near[1][0])
    slope = max(slope, 0.25)  # litres rise with k; a flat stretch must not stall the search
    step = min(max((t - near[0][1]) / slope, -math.log(4.0)), math.log(4.0))
    return math.exp(near[0][0] + step)


def matched(
    mission: str,
    sets: tuple[str, ...],
    law: str,
    seed: int,
    target: float,
    tol: float,
    max_runs: int,
    first: dict[str, float],
) -> tuple[float, dict[str, float], int]:
    """The run of `sets` at the gain factor whose litres are nearest `target` (within tol when
    it could), that factor, and how many runs it took; `first` is its run at the law's gain."""
    k0 = LAWS[law]
    points: list[tuple[float, dict[str, float]]] = [(1.0, first)]
    while len(points) < max_runs and abs(points[-1][1]["litres"] / target - 1.0) > tol:
        scale = _next_gain(points, target)
        got = run_one(mission, (*sets, *law_sets(law, k0 * scale)), seed)
        points.append((scale, got))
        print(
            f"  {law} seed {seed}: k x {scale:.4f} -> {got['litres']:.2f} L (target {target:.2f}), "
            f"pest {got['pest']:.3f}, {got['wall_s']:.0f} s",
            file=sys.stderr,
            flush=True,
        )
    best = min(points, key=lambda p: abs(p[1]["litres"] / target - 1.0))
    return best[0], best[1], len(points)


def one_seed(task: tuple[str, tuple[str, ...], str, str, int, float, int, str]) -> dict[str, object]:
    """One law and seed at the same litres: both rules at the law's gain, then the one that
    sprayed more (or the rule, with --scale rule) scaled down to the other's litres."""
    mission, base, law, rule, seed, tol, max_runs, how = task
    k0 = law_sets(law, LAWS[law])
    ref = run_one(mission, (*base, *RULES[EMPTY], *k0), seed)
    got = run_one(mission, (*base, *RULES[rule], *k0), seed)
    out: dict[str, object] = {"law": law, "seed": seed, "ref_scale": 1.0, "scale": 1.0}
    if how == "rule" or got["litres"] > ref["litres"]:
        scale, got, runs = matched(
            mission, (*base, *RULES[rule]), law, seed, ref["litres"], tol, max_runs, got
        )
        out["scale"] = scale
    else:
        scale, ref, runs = matched(
            mission, (*base, *RULES[EMPTY]), law, seed, got["litres"], tol, max_runs, ref
        )
        out["ref_scale"] = scale
    return {**out, "ref": ref, "rule": got, "runs": runs + 1}


def one_native(task: tuple[str, tuple[str, ...], str, str, int]) -> dict[str, object]:
    """One law, rule and seed at the law's own gain."""
    mission, base, law, rule, seed = task
    got = run_one(mission, (*base, *RULES[rule], *law_sets(law, LAWS[law])), seed)
    return {"law": law, "rule": rule, "seed": seed, "got": got}


def _ms(v: np.ndarray) -> str:
    """Mean ± sd (0 for one value)."""
    return f"{v.mean():+.3f} ± {v.std(ddof=1) if len(v) > 1 else 0.0:.3f}"


def print_matched(results: list[dict[str, object]], law: str, rule: str, tol: float) -> None:
    """Per seed rows and the paired differences at the same litres for one law."""
    rows = sorted((r for r in results if r["law"] == law), key=lambda r: int(r["seed"]))  # type: ignore[call-overload]
    print(f"\n{law} (k = {LAWS[law]:g}): the rule that sprayed more scaled down to the other's litres")
    head = (
        "seed",
        "empty pest",
        "empty L",
        "empty k x",
        "rule k x",
        "rule L",
        "rule pest",
        "d pest",
        "refills e/r",
        "queue s/refill e/r",
        "runs",
    )
    print(" ".join(f"{h:>12}" for h in head))
    d, ok = [], []
    for r in rows:
        ref, got = r["ref"], r["rule"]
        assert isinstance(ref, dict) and isinstance(got, dict)
        within = abs(got["litres"] / ref["litres"] - 1.0) <= tol * (1 + 1e-9)
        dp = got["pest"] - ref["pest"]
        cells = (
            f"{r['seed']}",
            f"{ref['pest']:.3f}",
            f"{ref['litres']:.2f}",
            f"{r['ref_scale']:.4f}",
            f"{r['scale']:.4f}",
            f"{got['litres']:.2f}",
            f"{got['pest']:.3f}",
            f"{dp:+.3f}" + ("" if within else "*"),
            f"{ref['refills']:.0f}/{got['refills']:.0f}",
            f"{ref['queue_per_refill_s']:.1f}/{got['queue_per_refill_s']:.1f}",
            f"{r['runs']}",
        )
        print(" ".join(f"{c:>12}" for c in cells))
        if within:
            d.append(dp)
        ok.append(within)
    if not d:
        print("  no seed matched within the tolerance")
        return
    v = np.array(d)
    print(
        f"  {law}: {rule} - {EMPTY} at the same litres (within {tol:.0%}; * = not matched, left "
        f"out): final pest {_ms(v)} (min {v.min():+.3f}, max {v.max():+.3f}); {rule} lower on "
        f"{int(np.sum(v < 0))}/{len(v)} seeds, '{EMPTY}' lower on {int(np.sum(v > 0))}/{len(v)}"
        f"{'' if all(ok) else f'; {len(ok) - len(v)} unmatched'}"
    )


def print_native(results: list[dict[str, object]], law: str) -> None:
    """Every rule at the law's own gain: mean ± sd per rule and the paired differences."""
    got: dict[str, list[dict[str, float]]] = {}
    for r in sorted(results, key=lambda r: int(r["seed"])):  # type: ignore[call-overload]
        if r["law"] == law:
            got.setdefault(str(r["rule"]), []).append(r["got"])  # type: ignore[arg-type]
    print(f"{'law':13} {'rule':20} " + " ".join(f"{k:>17}" for k in KEYS) + f" {'wall s':>7}")
    for rule, runs in got.items():
        cells = []
        for k in (*KEYS, "wall_s"):
            v = np.array([g[k] for g in runs])
            cells.append(f"{v.mean():9.3f} ± {v.std(ddof=1) if len(v) > 1 else 0.0:5.3f}")
        print(f"{law:13} {rule:20} " + " ".join(f"{c:>17}" for c in cells[:-1]) + f" {cells[-1][:9]:>7}")
    for rule, other in NATIVE_PAIRS:
        d = np.array([g["pest"] for g in got[rule]]) - np.array([g["pest"] for g in got[other]])
        dl = np.array([g["litres"] for g in got[rule]]) - np.array([g["litres"] for g in got[other]])
        print(
            f"  {law}: {rule} - {other}: final pest {_ms(d)} (min {d.min():+.4f}, max {d.max():+.4f}; "
            f"lower on {int(np.sum(d < 0))}/{len(d)} seeds), litres {dl.mean():+.2f} "
            f"(min {dl.min():+.2f}, max {dl.max():+.2f})"
        )


def main() -> None:
    """Run every law x seed (x rule with --native) and print the tables."""
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--mission", default=str(ROOT / "missions" / "demo-field.toml"))
    ap.add_argument("--seeds", type=int, default=5, help="sensor-noise seeds 1..N")
    ap.add_argument("--first-seed", type=int, default=1)
    ap.add_argument("--tank-l", type=float, default=5.0, help="litres per tank (the demo's is 20)")
    ap.add_argument("--refill-s", type=float, default=20.0)
    ap.add_argument("--station", default="60,12", help="the one tender's x,y in metres")
    ap.add_argument("--law", choices=[*LAWS, "all"], default="all")
    ap.add_argument("--rule", choices=[STAGGERED.split()[0], THRESHOLD.split()[0]], default="staggered")
    ap.add_argument("--tol", type=float, default=0.01, help="litres match, relative")
    ap.add_argument("--max-runs", type=int, default=8, help="rule runs per seed to match the litres")
    ap.add_argument(
        "--scale", choices=["auto", "rule"], default="auto", help="auto: the one that sprays more, down"
    )
    ap.add_argument("--jobs", type=int, default=1, help="seeds run in parallel processes")
    ap.add_argument("--native", action="store_true", help="every rule at the law's own gain instead")
    args = ap.parse_args()
    x, y = (float(v) for v in args.station.split(","))
    base = (
        f"vehicles.tank_l={args.tank_l}",
        f"refill.refill_s={args.refill_s}",
        f"refill.station_m=[{x}, {y}]",
        "refill.stations=1",
    )
    seeds = list(range(args.first_seed, args.first_seed + args.seeds))
    laws = list(LAWS) if args.law == "all" else [args.law]
    rule = STAGGERED if args.rule == "staggered" else THRESHOLD
    print(
        f"demo field, 4 drones, one tender at ({x:g}, {y:g}) m, {args.tank_l:g} L tanks, "
        f"{args.refill_s:g} s refill, seeds {seeds[0]}..{seeds[-1]}"
    )
    t0 = time.perf_counter()
    with ProcessPoolExecutor(max_workers=max(args.jobs, 1)) as pool:
        if args.native:
            tasks = [(args.mission, base, law, r, s) for law in laws for r in RULES for s in seeds]
            results = list(pool.map(one_native, tasks))
            for law in laws:
                print_native(results, law)
        else:
            mtasks = [
                (args.mission, base, law, rule, s, args.tol, args.max_runs, args.scale)
                for law in laws
                for s in seeds
            ]
            results = list(pool.map(one_seed, mtasks))
            for law in laws:
                print_matched(results, law, rule, args.tol)
    print(f"\nwall {time.perf_counter() - t0:.0f} s")


if __name__ == "__main__":
    main()
