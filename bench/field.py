"""Benchmark of the field model; prints tables (never a timed test).

Time-fractional alpha = 0.7, dt = 0.002, 3000 steps (the paper's Example I horizon), homogeneous
Neumann, point source 20 e^-t at (0.8, 0.2): exact vs fast (SOE) L1 history, and the fast history
with the general sparse-LU solver as the in-process baseline for the spectral (DCT) solver.
Then the step against its limit: SciPy's DCT-I backward Euler on the same grid and source (the
integer-order step with nothing but the two transforms each way), alpha = 0.7 (fast history)
and alpha = 1 (FieldModel's backward Euler), in one process, interleaved in blocks of steps,
CPU time (`time.process_time`). Then space-fractional beta = 1.7 (Crank-Nicolson): time per step
vs grid size and its growth.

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
import scipy.fft as sfft

from cropduster.field import FieldModel, Grid, Neumann, PointSource


def example_one(
    nodes: int, history: str, solver: str = "auto", horizon: float | None = None, alpha: float = 0.7
) -> FieldModel:
    src = PointSource((0.8, 0.2), lambda t: 20.0 * math.exp(-t))
    return FieldModel(
        Grid(nodes - 1, nodes - 1),
        diffusivity=0.01,
        dt=0.002,
        alpha=alpha,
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


class DctBackwardEuler:
    """The limit: backward Euler for Example I's problem (alpha = 1) by SciPy's DCT-I, homogeneous
    Neumann, the same point source; per step the source, the right-hand side and four transforms."""

    def __init__(self, nodes: int, dt: float = 0.002, k: float = 0.01) -> None:
        n = nodes - 1
        self.grid = Grid(n, n)
        ev = -4.0 * n**2 * np.sin(np.pi * np.arange(n + 1) / (2 * n)) ** 2
        self.denom = 1.0 / dt - k * (ev[:, None] + ev[None, :])
        self.src = PointSource((0.8, 0.2), lambda t: 20.0 * math.exp(-t))
        self.u = np.zeros(self.grid.shape)
        self.dt, self.t = dt, 0.0

    def step(self) -> None:
        """One backward Euler step."""
        self.t += self.dt
        r = self.u / self.dt + self.src(self.grid, self.t)
        a = sfft.dct(sfft.dct(r, type=1, axis=1), type=1, axis=0)
        a /= self.denom
        self.u = sfft.idct(sfft.idct(a, type=1, axis=1), type=1, axis=0)


def _limit_here(nodes: int, steps: int, block: int) -> dict:
    """CPU seconds of `steps` steps of each stepper, interleaved in blocks (one process)."""
    steppers = {
        "DCT-I BE": DctBackwardEuler(nodes),
        "alpha=0.7": example_one(nodes, "fast"),
        "alpha=1": example_one(nodes, "fast", alpha=1.0),
    }
    cpu = dict.fromkeys(steppers, 0.0)
    for s in steppers.values():
        s.step()  # compile / warm caches
    done = 0
    while done < steps:
        n = min(block, steps - done)
        for name, s in steppers.items():
            c = time.process_time()
            for _ in range(n):
                s.step()
            cpu[name] += time.process_time() - c
        done += n
    be = steppers["DCT-I BE"]
    m1 = steppers["alpha=1"]
    assert isinstance(be, DctBackwardEuler) and isinstance(m1, FieldModel)
    cpu["same"] = float(np.abs(be.u - m1.values).max() / np.abs(be.u).max())
    return cpu


def limit(steps: int, sizes: tuple[int, ...]) -> None:
    print(f"\n## The step against its limit: {steps} steps, CPU s, interleaved in blocks of 100")
    print(f"{'nodes':>9} {'DCT-I BE':>9} {'a=0.7':>8} {'ratio':>6} {'a=1':>8} {'ratio':>6}  a=1 vs DCT-I BE")
    ctx = multiprocessing.get_context("spawn")
    for nodes in sizes:
        with ctx.Pool(1) as pool:
            c = pool.apply(_limit_here, (nodes, steps, 100))
        base = c["DCT-I BE"]
        print(
            f"{nodes:>5}x{nodes:<3} {base:9.2f} {c['alpha=0.7']:8.2f} {c['alpha=0.7'] / base:5.2f}x "
            f"{c['alpha=1']:8.2f} {c['alpha=1'] / base:5.2f}x  max rel. difference {c['same']:.1e}"
        )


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
    limit(steps, (201, 513))
    riesz(3 if args.quick else 10)


if __name__ == "__main__":
    main()
