"""The estimate-error table of docs/results.md: Example I's truth, 29 x 29 and 8 x 8 sensors,
noise 0 / 1 % / 5 % of the peak reading, the estimator beside the two baselines.

    python bench/estimator_accuracy.py [--t-end 6]
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from cropduster.config import load_mission
from cropduster.estimator_eval import accuracy


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--t-end", type=float, default=6.0)
    ap.add_argument("--mission", default="missions/paper-example-1.toml")
    args = ap.parse_args()
    snaps = list(np.arange(0.5, args.t_end + 1e-9, 0.5))
    print("| sensors | noise | sigma | estimate block / node | linear block / node "
          "| RBF block / node (smoothing) | est / best baseline (block) | coverage +-2 std |")
    print("|---|---|---|---|---|---|---|---|")
    for mesh in (29, 8):
        m = load_mission(args.mission, [f"sensors.mesh=[{mesh},{mesh}]", f"run.t_end={args.t_end}"])
        for frac in (0.0, 0.01, 0.05):
            t0 = time.perf_counter()
            a = accuracy(m, noise_fraction=frac, snapshots_s=snaps)
            best = min(a.linear_block, a.rbf_block)
            print(f"| {mesh}x{mesh} | {100 * frac:g} % | {a.noise_std:.3g} | {a.estimate_block:.3f} / "
                  f"{a.estimate_node:.3f} | {a.linear_block:.3f} / {a.linear_node:.3f} | {a.rbf_block:.3f} / "
                  f"{a.rbf_node:.3f} ({a.rbf_smoothing:g}) | {a.estimate_block / best:.2f} | "
                  f"{a.coverage:.2f} |  <!-- {time.perf_counter() - t0:.0f} s -->", flush=True)


if __name__ == "__main__":
    main()
