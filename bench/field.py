"""Benchmark of the field model; prints tables (never a timed test).

Time-fractional alpha = 0.7, dt = 0.002, 3000 steps (the paper's Example I horizon), homogeneous
Neumann, point source 20 e^-t at (0.8, 0.2): exact vs fast (SOE) L1 history, and the fast history
with the general sparse-LU solver as the in-process baseline for the spectral (DCT) solver.
Then space-fractional beta = 1.7 (Crank-Nicolson): time per step vs grid size and its growth.

    python bench/field.py            # everything that fits a few minutes on 2 cores
    python bench/field.py --quick    # fewer steps, for a smoke run
"""

from __future__ import annotations

import argparse
import math
import multiprocessing
import resource
import statistics
import time
import tracemalloc

import numpy as np

from cropduster.field import FieldModel, Grid, Neumann, PointSource


def example_one(nodes: int, history: str, solver: str = "auto", horizon: float | None = None) -> FieldModel:
    src = PointSource((0.8, 0.2), lambda t: 20.0 * math.exp(-t))
    return FieldModel(
        Grid(nodes - 1, nodes - 1),
        diffusivity=0.01,
        dt=0.002,
        alpha=0.7,
        boundary=Neumann(),
        source=src,
        history=history,
        solver=solver,
        horizon=horizon,
    )


def run(nodes: int, history: str, steps: int, solver: str = "auto", horizon: float | None = None) -> dict:
    """One case in a fresh process, so its peak RSS is its own (tracemalloc misses native buffers)."""
    ctx = multiprocessing.get_context("spawn")
    with ctx.Pool(1) as pool:
        return pool.apply(_run_here, (nodes, history, steps, solver, horizon))


def _run_here(nodes: int, history: str, steps: int, solver: str, horizon: float | None) -> dict:
    rss0 = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    tracemalloc.start()
    t0 = time.perf_counter()
    m = example_one(nodes, history, solver, horizon)
    m.step()  # compile / warm caches outside the per-step figures
    per_step = []
    for _ in range(steps - 1):
        s = time.perf_counter()
        m.step()
        per_step.append(time.perf_counter() - s)
    wall = time.perf_counter() - t0
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    early = statistics.median(per_step[90:110]) if steps > 110 else float("nan")
    late = statistics.median(per_step[-20:])
    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024  # Linux: KiB
    return dict(
        wall=wall,
        early=early,
        late=late,
        peak=peak,
        rss=rss,
        rss0=rss0 * 1024,
        amount=m.amount(),
        values=m.values.copy(),
    )


def fmt_ms(s: float) -> str:
    return "   n/a" if math.isnan(s) else f"{1e3 * s:8.3f}"


def time_fractional(steps: int, exact_max_nodes: int) -> None:
    print(f"\n## Caputo alpha = 0.7, dt = 0.002, {steps} steps, Neumann, point source 20 e^-t")
    print(
        f"{'nodes':>9} {'history':>8} {'solver':>8} {'wall s':>8} {'ms/step@100':>12} "
        f"{'ms/step@end':>12} {'late/early':>10} {'numpy MiB':>9} {'RSS MiB':>8} {'vs fast':>8}"
    )
    for nodes in (29, 201, 513):
        # "fast": the model's default SOE horizon (1e5 steps: 40 exponentials at alpha = 0.7);
        # "fast/2T": `horizon=` twice the run, for a caller who knows its length (32 exponentials)
        rows = {
            "fast": run(nodes, "fast", steps),
            "fast/2T": run(nodes, "fast", steps, horizon=2 * steps * 0.002),
        }
        if nodes <= 201:
            rows["fast+sparseLU"] = run(nodes, "fast", steps, solver="sparse")
        if nodes <= exact_max_nodes:
            rows["exact"] = run(nodes, "exact", steps)
        base = rows["fast"]
        for name, r in rows.items():
            hist = name.split("+")[0]
            solver = "sparseLU" if "sparse" in name else "spectral"
            print(
                f"{nodes:>5}x{nodes:<3} {hist:>8} {solver:>8} {r['wall']:8.2f} {fmt_ms(r['early']):>12} "
                f"{fmt_ms(r['late']):>12} {r['late'] / r['early']:10.2f} {r['peak'] / 2**20:9.1f} "
                f"{r['rss'] / 2**20:8.0f} "
                f"{r['wall'] / base['wall']:8.2f}x"
            )
        if "exact" in rows:
            diff = (
                np.abs(rows["exact"]["values"] - base["values"]).max() / np.abs(rows["exact"]["values"]).max()
            )
            print(f"{'':>9} fast vs exact: max relative difference {diff:.2e} (tolerance 1e-9)")
        else:
            est = steps * nodes * nodes * 8 / 2**30
            print(f"{'':>9} exact history skipped at this size: it would store {est:.1f} GiB of differences")


def riesz(steps: int) -> None:
    print(f"\n## Riesz beta = 1.7, Crank-Nicolson, Dirichlet 0, dt = 0.002 ({steps} timed steps)")
    print(f"{'nodes':>11} {'setup s':>8} {'ms/step':>9}")
    sizes, per = [], []
    for nodes in (129, 257, 513, 1025):
        t0 = time.perf_counter()
        src = PointSource((0.75, 0.35), lambda t: 20.0 * math.exp(-t))
        m = FieldModel(Grid(nodes - 1, nodes - 1), diffusivity=0.01, dt=0.002, beta=1.7, source=src)
        m.step()
        setup = time.perf_counter() - t0
        times = []
        for _ in range(steps):
            s = time.perf_counter()
            m.step()
            times.append(time.perf_counter() - s)
        t = statistics.median(times)
        sizes.append(nodes * nodes)
        per.append(t)
        print(f"{nodes:>5}x{nodes:<5} {setup:8.2f} {1e3 * t:9.2f}")
    slope = np.polyfit(np.log(sizes), np.log(per), 1)[0]
    print(f"growth: time per step ~ (nodes)^{slope:.2f}  (i.e. ~ n^{2 * slope:.2f} for n x n)")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true", help="300 steps, no exact history above 29x29")
    ap.add_argument("--exact-max-nodes", type=int, default=201, help="largest grid for the exact history")
    args = ap.parse_args()
    steps = 300 if args.quick else 3000
    time_fractional(steps, 29 if args.quick else args.exact_max_nodes)
    riesz(3 if args.quick else 10)


if __name__ == "__main__":
    main()
