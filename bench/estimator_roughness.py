"""The demo's estimate against its truth over the last 240 s (the closed loop in process: truth,
sensors, drones' own sensors, the Controller on the model estimator): total variation and the
high-frequency (Laplacian) energy of each, their ratios, and the node error, every 10 s.

    python bench/estimator_roughness.py [--from-s 360] [--set key=value ...]

A chequered ringing in the estimate shows as a total-variation ratio well above 1 and a
Laplacian-energy ratio of tens (docs/results.md, the estimator).
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from cropduster.config import load_mission
from cropduster.estimator.evaluation import node_error, roughness
from cropduster.simulation.closed_loop import EstimateEvent, SimOptions, StepEvent, evolve

DEMO = "missions/demo-field.toml"


def demo_rows(
    overrides: tuple[str, ...] = (), from_s: float = 360.0
) -> list[tuple[float, float, float, float]]:
    """(t, TV estimate / truth, Laplacian energy estimate / truth, node error) at every estimate
    from `from_s` on; the truth is the world's field after the step that ended at t."""
    m = load_mission(DEMO, list(overrides))
    truth = None
    rows = []
    for ev in evolve(m, SimOptions()):
        if isinstance(ev, StepEvent):
            truth = ev.values
        elif isinstance(ev, EstimateEvent) and truth is not None and ev.t >= from_s - 1e-9:
            tv_e, hf_e = roughness(ev.mean)
            tv_t, hf_t = roughness(truth)
            rows.append((ev.t, tv_e / tv_t, hf_e / hf_t, node_error(ev.mean, truth)))
    return rows


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--from-s", type=float, default=360.0)
    ap.add_argument("--set", action="append", default=[])
    args = ap.parse_args()
    t0 = time.perf_counter()
    rows = np.array(demo_rows(tuple(args.set), args.from_s))
    print("| t s | TV est / truth | Laplacian energy est / truth | node error |")
    print("|---|---|---|---|")
    for t, tv, hf, err in rows[::5]:
        print(f"| {t:.0f} | {tv:.2f} | {hf:.1f} | {err:.3f} |")
    tv, hf, err = rows[:, 1:].mean(axis=0)
    print(f"| mean over t >= {args.from_s:g} s | {tv:.2f} | {hf:.1f} | {err:.3f} |")
    print(f"({len(rows)} estimates, {time.perf_counter() - t0:.0f} s)")


if __name__ == "__main__":
    main()
