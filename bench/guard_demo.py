"""Does the on-board pump guard change anything while all is well? `cropduster demo` flown twice,
with the guard prepared (the default) and with --no-guard, then their results side by side: the
world's pest amount at the end and its fraction of the peak, the planner's estimate, the pest the
sprays removed, the litres sprayed (the application record's, from the vehicles' own pump
output), and how often the planner saw the guard force a pump off while it was spraying (its
"pump guard forces the pump off while spraying" warnings, and the emulated vehicles' own "script
forced output" events: a running output stopped by the guard; expected 0). Both worlds start at
the planner's mission time 0 (cropduster/cli/demo.py), so the guard's preparation gives neither a
head start; the readings' measured clock offset is printed beside it.

    python bench/guard_demo.py [--speedup 10] [--out bench-guard]
    python bench/guard_demo.py --noise     # both runs without the guard: the demo's own spread

Prints one table; exits 1 when a figure differs by more than 2 % or the guard forced a pump off,
2 when a run's command lag p99 passed LAG_OK_S (the machine was too busy for the planner to keep
its clock: the two runs then differ by the load, not by the guard; measured 24 Dec 2026 at load
average 15 on 2 cores, p99 lags of 12-98 s moved the end amount by 20-43 %).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

FIGURES = ("amount_truth", "final_over_peak", "amount_estimate")
TOLERANCE = 0.02
LAG_OK_S = 1.0  # vehicles.link_timeout_s of the demo mission


def run_demo(out: Path, speedup: float, guard: bool) -> tuple[dict, dict | None, int, float]:
    """One demo run: (its summary.json, record.json, the guard's forced-off count, wall seconds)."""
    cmd = [sys.executable, "-m", "cropduster", "demo", "--out", str(out), "--speedup", str(speedup)]
    if not guard:
        cmd.append("--no-guard")
    t0 = time.monotonic()
    r = subprocess.run(cmd, capture_output=True, text=True, env=dict(os.environ, PYTHONUNBUFFERED="1"))
    wall = time.monotonic() - t0
    if r.returncode != 0:
        sys.exit(
            f"demo {'with' if guard else 'without'} the guard failed ({r.returncode}): {r.stderr[-2000:]}"
        )
    forced = r.stderr.count("pump guard forces the pump off while spraying")
    events = out / "emulator" / "events.csv"  # the vehicles' own record of a stopped output
    if events.exists():
        forced += events.read_text().count("script forced output")
    record = out / "record.json"
    rec = json.loads(record.read_text()) if record.exists() else None
    return json.loads((out / "summary.json").read_text()), rec, forced, wall


def last(value):
    """The end value of a series (or the value itself)."""
    return value[-1] if isinstance(value, list) else value


def figures(summary: dict, record: dict | None) -> dict[str, float]:
    """The compared figures of one run: the world's amount at the end and its fraction of the
    peak, the estimate at the end, the pest the sprays removed, the litres sprayed."""
    out = {key: float(last(summary[key])) for key in FIGURES if key in summary}
    removed = summary.get("removed_by_sysid") or {}
    if removed:
        out["removed"] = float(sum(float(last(v)) for v in removed.values()))
    if record is not None:
        out["litres"] = float(record["total_l"])
    return out


def main() -> int:
    """Both runs, the table, the verdict."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--speedup", type=float, default=10.0)
    ap.add_argument("--out", type=Path, default=Path("bench-guard"))
    ap.add_argument("--noise", action="store_true", help="both runs without the guard: the noise floor")
    a = ap.parse_args()
    with_guard, rec_g, forced, wall_g = run_demo(a.out / "guard", a.speedup, not a.noise)
    without, rec_n, _, wall_n = run_demo(a.out / "no-guard", a.speedup, False)
    fg, fn = figures(with_guard, rec_g), figures(without, rec_n)
    print(f"demo at speedup {a.speedup:g}: {wall_g:.0f} s with the guard, {wall_n:.0f} s without")
    print(f"{'figure':<18}{'guard':>12}{'no guard':>12}{'diff %':>9}")
    worst = 0.0
    for key in fg:
        if key not in fn:
            continue
        diff = abs(fg[key] - fn[key]) / max(abs(fn[key]), 1e-12)
        worst = max(worst, diff)
        print(f"{key:<18}{fg[key]:>12.4f}{fn[key]:>12.4f}{100 * diff:>9.2f}")
    print(f"guard forced a pump off while spraying: {forced} times")
    lags = {name: float(s["lag_s"]["p99"]) for name, s in (("guard", with_guard), ("no guard", without))}
    runs = (("guard", with_guard), ("no guard", without))
    offsets = {name: s.get("truth_offset_s") for name, s in runs}
    sensed = {name: s.get("sensor_offset_s") for name, s in runs}
    print(f"command lag p99 (s): {lags}")
    print(f"world time - mission time (s): {offsets}; the readings' measured offset (s): {sensed}")
    if max(lags.values()) > LAG_OK_S:
        print(f"inconclusive: a run's command lag p99 exceeded {LAG_OK_S:g} s (the machine was too busy)")
        return 2
    return 0 if worst <= TOLERANCE and forced == 0 else 1


if __name__ == "__main__":
    sys.exit(main())
