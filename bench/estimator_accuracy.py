"""The estimate-error table of docs/results.md: Example I's truth, 29 x 29 and 8 x 8 sensors,
noise 0 / 1 % / 5 % of the peak reading, the estimator beside the two baselines.

    python bench/estimator_accuracy.py [--t-end 6]
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from cropduster.config import load_mission
from cropduster.estimator.evaluation import accuracy, disc_amounts, peak_reading, square_mission, truth_run


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--t-end", type=float, default=6.0)
    ap.add_argument("--mission", default="missions/paper-example-1.toml")
    args = ap.parse_args()
    snaps = list(np.arange(0.5, args.t_end + 1e-9, 0.5))
    print(
        "| sensors | noise | sigma | estimate block / node | linear block / node "
        "| RBF block / node (smoothing) | est / best baseline (block) | coverage +-2 std |"
    )
    print("|---|---|---|---|---|---|---|---|")
    for mesh in (29, 8):
        m = load_mission(args.mission, [f"sensors.mesh=[{mesh},{mesh}]", f"run.t_end_s={args.t_end}"])
        for frac in (0.0, 0.01, 0.05):
            t0 = time.perf_counter()
            a = accuracy(m, noise_fraction=frac, snapshots_s=snaps)
            best = min(a.linear_block, a.rbf_block)
            print(
                f"| {mesh}x{mesh} | {100 * frac:g} % | {a.noise_std:.3g} | {a.estimate_block:.3f} / "
                f"{a.estimate_node:.3f} | {a.linear_block:.3f} / {a.linear_node:.3f} | {a.rbf_block:.3f} / "
                f"{a.rbf_node:.3f} ({a.rbf_smoothing:g}) | {a.estimate_block / best:.2f} | "
                f"{a.coverage:.2f} |  <!-- {time.perf_counter() - t0:.0f} s -->",
                flush=True,
            )


UNSEEN_CENTRES = ((0.25, 0.7), (0.7, 0.3))
UNSEEN_SOURCES = [
    ("position_m = [0.25, 0.7]", '{ form = "pulse", amplitude = 6.0, start = 0.0, stop = 3.0 }'),
    ("position_m = [0.7, 0.3]", '{ form = "pulse", amplitude = 3.0, start = 1.0, stop = 100.0 }'),
]


def unseen_mission(mesh: int = 8, noise: float = 0.0):
    """Two sources the estimator is not told of: A (0.25, 0.7) at 6 until t = 3 (halfway), then
    off; B (0.7, 0.3) at 3 from t = 1 on. alpha = 0.8, Neumann, 60^2, 8 x 8 sensors."""
    return square_mission(alpha=0.8, nx=60, mesh=mesh, noise=noise, t_end=6.0, sources=UNSEEN_SOURCES)


def unseen_rows(mesh: int = 8, noise_fraction: float = 0.05, times=(1.0, 2.0, 2.9, 4.0, 6.0)):
    """(t, amount near A: truth, estimate; near B: truth, estimate; source rate near A, B)."""
    from cropduster.estimator.filter import Estimator

    m = unseen_mission(mesh)
    sigma = noise_fraction * peak_reading(m)
    m = unseen_mission(mesh, sigma)
    est = Estimator(m)
    rows, want = [], list(times)
    for snap in truth_run(m):
        est.update(snap.t_s, snap.readings)
        if want and snap.t_s >= want[0] - 1e-9:
            want.pop(0)
            g = est.grid
            tru = disc_amounts(g, snap.truth, UNSEEN_CENTRES, 0.15)
            got = disc_amounts(g, est.mean, UNSEEN_CENTRES, 0.15)
            rate = disc_amounts(g, est.source_rate, UNSEEN_CENTRES, 0.15)
            rows.append((snap.t_s, tru[0], got[0], tru[1], got[1], rate[0], rate[1]))
    return sigma, rows


def print_unseen() -> None:
    sigma, rows = unseen_rows()
    print(
        f"\nUnseen case (8x8 sensors, noise 5 % of the peak reading = {sigma:.3g}); amounts within "
        "0.15 of each source, and the estimated source rate there (true: A 6 until t = 3 then 0; "
        "B 3 from t = 1)"
    )
    print("| t | A truth | A estimate | B truth | B estimate | A rate est | B rate est |")
    print("|---|---|---|---|---|---|---|")
    for r in rows:
        print("| " + " | ".join(f"{v:.2f}" for v in r) + " |")


if __name__ == "__main__":
    main()
    print_unseen()
