"""Does the on-board pump guard change anything while all is well? `cropduster demo` flown twice,
with the guard prepared (the default) and with --no-guard, then their results side by side: the
world's pest amount at the end and its fraction of the peak, the planner's estimate, the pest the
sprays removed, the payload left, and how often the planner saw the guard force a pump off while
it was spraying (its "pump guard forces the pump off while spraying" warnings, and the emulated
vehicles' own "script forced output" events: a running output stopped by the guard; expected 0).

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


def run_demo(out: Path, speedup: float, guard: bool) -> tuple[dict, int, float]:
    """One demo run: (its summary.json, the guard's forced-off warnings, wall seconds)."""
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
    return json.loads((out / "summary.json").read_text()), forced, wall


def last(value):
    """The end value of a series (or the value itself)."""
    return value[-1] if isinstance(value, list) else value


def figures(summary: dict) -> dict[str, float]:
    """The compared figures of one summary: the world's amount at the end and its fraction of
    the peak, the estimate at the end, the pest the sprays removed, the payload left."""
    out = {key: float(last(summary[key])) for key in FIGURES if key in summary}
    removed = summary.get("removed_by_sysid") or {}
    if removed:
        out["removed"] = float(sum(float(last(v)) for v in removed.values()))
    out["payload_left"] = float(sum(float(v["payload_left"]) for v in summary.get("vehicles", [])))
    return out


def main() -> int:
    """Both runs, the table, the verdict."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--speedup", type=float, default=10.0)
    ap.add_argument("--out", type=Path, default=Path("bench-guard"))
    ap.add_argument("--noise", action="store_true", help="both runs without the guard: the noise floor")
    a = ap.parse_args()
    with_guard, forced, wall_g = run_demo(a.out / "guard", a.speedup, not a.noise)
    without, _, wall_n = run_demo(a.out / "no-guard", a.speedup, False)
    fg, fn = figures(with_guard), figures(without)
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
    offsets = {name: s.get("truth_offset_s") for name, s in (("guard", with_guard), ("no guard", without))}
    print(f"command lag p99 (s): {lags}; world started before the mission clock (s): {offsets}")
    if max(lags.values()) > LAG_OK_S:
        print(f"inconclusive: a run's command lag p99 exceeded {LAG_OK_S:g} s (the machine was too busy)")
        return 2
    return 0 if worst <= TOLERANCE and forced == 0 else 1


if __name__ == "__main__":
    sys.exit(main())
