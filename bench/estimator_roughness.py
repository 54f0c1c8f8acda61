"""The demo's estimate against its truth over the last 240 s (the closed loop in process: truth,
sensors, drones' own sensors, the Controller on the model estimator): the chequer energy on the
estimator's control grid, total variation and the high-frequency (Laplacian) energy of each, their
ratios, and the node error, every 10 s; then the loop's own figures (final/peak, amounts).

    python bench/estimator_roughness.py [--from-s 360] [--set key=value ...]

A chequered ringing in the estimate shows as a chequer-energy ratio of tens: the chequer sits at
the control grid's spacing (about the sensor spacing), which the model grid's Laplacian, dominated
by the truth's one-node spike at the point source, does not see (docs/results.md, the estimator).
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from cropduster.config import load_mission
from cropduster.estimator.evaluation import chequer_energy, node_error, roughness
from cropduster.estimator.filter import Estimator
from cropduster.simulation.closed_loop import EstimateEvent, SampleEvent, SimOptions, StepEvent, evolve

DEMO = "missions/demo-field.toml"


def demo_run(overrides: tuple[str, ...] = (), from_s: float = 360.0) -> tuple[list[tuple[float, ...]], dict]:
    """Rows (t, chequer energy estimate / truth, TV estimate / truth, Laplacian energy estimate /
    truth, node error) at every estimate from `from_s` on, the truth being the world's field after
    the step that ended at t; and the loop's figures: final/peak of the readings' total, the true
    amount at the end and the estimated amount over it."""
    m = load_mission(DEMO, list(overrides))
    grid, coarse = None, None
    truth = None
    rows = []
    totals, amounts, estimated = [], [], 0.0
    for ev in evolve(m, SimOptions()):
        if isinstance(ev, StepEvent):
            truth = ev.values
        elif isinstance(ev, SampleEvent):
            totals.append(ev.total)
            amounts.append(ev.amount)
        elif isinstance(ev, EstimateEvent) and truth is not None:
            estimated = ev.amount
            if ev.t < from_s - 1e-9:
                continue
            if coarse is None:
                est = Estimator(m)
                grid, coarse = est.grid, est.control
            ch_e, ch_t = chequer_energy(grid, ev.mean, coarse), chequer_energy(grid, truth, coarse)
            tv_e, hf_e = roughness(ev.mean)
            tv_t, hf_t = roughness(truth)
            rows.append((ev.t, ch_e / ch_t, tv_e / tv_t, hf_e / hf_t, node_error(ev.mean, truth)))
    figures = {
        "final_over_peak": totals[-1] / max(totals),
        "amount_final": amounts[-1],
        "estimated_over_true_final": estimated / amounts[-1],
    }
    return rows, figures


def demo_rows(overrides: tuple[str, ...] = (), from_s: float = 360.0) -> list[tuple[float, ...]]:
    """The rows of `demo_run` alone."""
    return demo_run(overrides, from_s)[0]


def main() -> None:
    """Print the rows every 10 s, their means and the loop's figures."""
    ap = argparse.ArgumentParser()
    ap.add_argument("--from-s", type=float, default=360.0)
    ap.add_argument("--set", action="append", default=[])
    args = ap.parse_args()
    t0 = time.perf_counter()
    rows, figures = demo_run(tuple(args.set), args.from_s)
    table = np.array(rows)
    print("| t s | chequer energy est / truth | TV est / truth | Laplacian energy est / truth | node error |")
    print("|---|---|---|---|---|")
    for t, ch, tv, hf, err in table[::5]:
        print(f"| {t:.0f} | {ch:.2f} | {tv:.2f} | {hf:.1f} | {err:.3f} |")
    ch, tv, hf, err = table[:, 1:].mean(axis=0)
    print(f"| mean over t >= {args.from_s:g} s | {ch:.2f} | {tv:.2f} | {hf:.1f} | {err:.3f} |")
    print(
        f"final/peak {figures['final_over_peak']:.3f}, amount at the end {figures['amount_final']:.3f}, "
        f"estimated / true amount at the end {figures['estimated_over_true_final']:.3f}"
    )
    print(f"({len(table)} estimates, {time.perf_counter() - t0:.0f} s)")


if __name__ == "__main__":
    main()
