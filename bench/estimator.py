"""Time of one Estimator.update per sensor period (10 model steps + one analysis) on grids 61^2,
129^2, 257^2 with 64, 841 and 4096 readings, and the memory held after 10^4 updates.

    python bench/estimator.py [--updates 30] [--memory-updates 10000]

Missions are built here: Example I's model (alpha 0.7, Neumann, dt 0.002, readings every 0.02) on
an n x n grid, a k x k sensor mesh, noise 1 % of the readings' scale. Never a timed test.
"""

from __future__ import annotations

import argparse
import gc
import os
import statistics
import time
import tracemalloc

import numba
import numpy as np

from cropduster.config import load_mission
from cropduster.estimator.evaluation import truth_run
from cropduster.estimator.filter import Estimator

GRIDS = (60, 128, 256)  # cells: 61^2, 129^2, 257^2 nodes
MESHES = (8, 29, 64)  # 64, 841, 4096 readings


def mission(cells: int, mesh: int, t_end: float):
    return load_mission(
        "missions/paper-example-1.toml",
        [
            f"model.nx={cells}",
            f"model.ny={cells}",
            f"sensors.mesh=[{mesh},{mesh}]",
            "sensors.noise_std=0.5",
            f"run.t_end_s={t_end}",
        ],
    )


def time_updates(cells: int, mesh: int, updates: int) -> tuple[float, float, float]:
    """Median and p99 wall time and median CPU time (ms) of one update after the first five."""
    m = mission(cells, mesh, 0.02 * (updates + 5))
    snaps = list(truth_run(m))
    est = Estimator(m)
    wall, cpu = [], []
    for s in snaps:
        t0, c0 = time.perf_counter(), time.process_time()
        est.update(s.t_s, s.readings)
        wall.append(time.perf_counter() - t0)
        cpu.append(time.process_time() - c0)
    steady = wall[5:]  # after the first layout/cache build
    return (
        1e3 * statistics.median(steady),
        1e3 * float(np.percentile(steady, 99)),
        1e3 * statistics.median(cpu[5:]),
    )


def memory_flat(updates: int) -> list[tuple[int, float]]:
    """Traced Python/numpy memory held by the estimator after n updates (64 readings, 61^2)."""
    m = mission(60, 8, 0.02 * (updates + 1))
    snaps = truth_run(m)
    tracemalloc.start()
    est = Estimator(m)
    marks = {1, 10, 100, 1000, updates // 2, updates}
    out = []
    for n, s in enumerate(snaps, start=1):
        est.update(s.t_s, s.readings)
        if n in marks:
            gc.collect()
            out.append((n, tracemalloc.get_traced_memory()[0] / 2**20))
        if n >= updates:
            break
    tracemalloc.stop()
    return out


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--updates", type=int, default=30)
    ap.add_argument("--memory-updates", type=int, default=10_000)
    ap.add_argument("--threads", type=int, default=0, help="numba threads (0: numba's default)")
    args = ap.parse_args()
    if args.threads:
        numba.set_num_threads(args.threads)
    print(f"load average before: {os.getloadavg()[0]:.1f}; numba threads {numba.get_num_threads()}")
    print("| grid | readings | median ms / update (wall) | p99 ms (wall) | median CPU ms |")
    print("|---|---|---|---|---|")
    for cells in GRIDS:
        for mesh in MESHES:
            med, p99, cpu = time_updates(cells, mesh, args.updates)
            print(f"| {cells + 1}^2 | {mesh * mesh} | {med:.1f} | {p99:.1f} | {cpu:.1f} |", flush=True)
    print()
    print("| updates | traced memory MiB (61^2, 64 readings; includes the truth run's readings) |")
    print("|---|---|")
    for n, mib in memory_flat(args.memory_updates):
        print(f"| {n} | {mib:.2f} |", flush=True)


if __name__ == "__main__":
    main()
