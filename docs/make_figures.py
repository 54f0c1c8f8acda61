"""Regenerate docs/figures/*.png (the figures of docs/results.md) from the shipped missions.

Usage: python docs/make_figures.py [--out docs/figures]   (about 2 minutes on 2 cores)
Runs the same code as `cropduster simulate` / `cropduster sweep` and prints the numbers quoted
in docs/results.md.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from cropduster import plots
from cropduster.config import load_mission
from cropduster.guidance.lawnmower import equal_pesticide
from cropduster.simulation.closed_loop import SimOptions, simulate

ROOT = Path(__file__).resolve().parents[1]
EX1 = ROOT / "missions" / "paper-example-1.toml"
EX2 = ROOT / "missions" / "paper-example-2.toml"
QUIET = dict(frames=0, snapshot_times=())


def _run(path: Path, sets: list[str] = (), control: bool = True, **kw):
    return simulate(load_mission(path, overrides=list(sets)), SimOptions(control=control, **{**QUIET, **kw}))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--out", type=Path, default=ROOT / "docs" / "figures")
    args = ap.parse_args()
    out = args.out
    out.mkdir(parents=True, exist_ok=True)

    on = _run(EX1, snapshot_times=None)
    off = _run(EX1, control=False)
    per = float(on.sprayed.sum()) / len(on.sprayed)  # the CVT run's pesticide per drone
    mow_m = equal_pesticide(load_mission(EX1), per)
    mow = simulate(mow_m, SimOptions(**QUIET))
    mow_sets = f"total {per:.5g} per drone, spray_max_rate {mow_m.vehicles.spray_max_rate:.4g}"
    plots.plot_total(
        [("CVT + original law", on.t, on.total), ("no control", off.t, off.total)],
        out / "example1-total.png",
        title="Example I (alpha = 0.7)",
        start_t=0.4,
    )
    ex1 = load_mission(EX1).field
    plots.plot_snapshots(
        on.snapshots,
        on.extent_m,
        out / "example1-snapshots.png",
        label=plots.TRUTH,
        sensors=on.sensor_positions_m,
        dpi=70,
        field=ex1.polygon,
        no_spray=ex1.no_spray,
    )
    plots.plot_total(
        [
            ("CVT + original law", on.t, on.total),
            ("lawnmower, same pesticide", mow.t, mow.total),
            ("no control", off.t, off.total),
        ],
        out / "example1-cvt-vs-lawnmower.png",
        title="Example I: CVT feedback vs uniform lawnmower",
        start_t=0.4,
    )
    print(
        f"Example I: peak {on.peak:.0f} at {on.peak_t:.2f}, final/peak {on.final / on.peak:.3f}"
        f" (no control {off.final / off.peak:.3f}); amount(t_end) CVT {on.amount[-1]:.3f}, "
        f"lawnmower {mow.amount[-1]:.3f}, none {off.amount[-1]:.3f}; final/peak lawnmower "
        f"{mow.final / mow.peak:.3f}; sprayed {on.sprayed.sum():.3f} vs {mow.sprayed.sum():.3f};"
        f" killed {on.killed.sum():.2f} vs {mow.killed.sum():.2f}; lawnmower: {mow_sets}"
    )

    for name, path, key, values, control in (
        ("alpha", EX1, "model.alpha", (0.7, 0.8, 0.9, 1.0), True),
        ("alpha-nocontrol", EX1, "model.alpha", (0.7, 0.8, 0.9, 1.0), False),
        ("kp", EX1, "vehicles.kp", tuple(range(1, 10)), True),
        ("beta", EX2, "model.beta", (2, 1.9, 1.7, 1.6, 1.5), True),
        ("beta-nocontrol", EX2, "model.beta", (2, 1.9, 1.7, 1.6, 1.5), False),
    ):
        curves = []
        for v in values:
            r = _run(path, [f"{key}={v}"], control=control)
            curves.append((f"{key.split('.')[-1]} = {v}", r.t, r.total))
            print(
                f"{name} {key}={v}: peak {r.peak:.0f} at {r.peak_t:.2f}, final/peak "
                f"{r.final / r.peak:.3f}, amount(t_end) {r.amount[-1]:.3f}"
            )
        title = f"{path.stem}: {key} sweep ({'control' if control else 'no control'})"
        plots.plot_overlay(curves, out / f"sweep-{name}.png", title=title)

    r2 = _run(EX2)
    o2 = _run(EX2, control=False)
    plots.plot_total(
        [("CVT + original law", r2.t, r2.total), ("no control", o2.t, o2.total)],
        out / "example2-total.png",
        title="Example II (beta = 1.7)",
        start_t=0.4,
    )


if __name__ == "__main__":
    main()
