"""Cost of ReadingValidator.check per call (cropduster.sensors.checks), the validation every
controller cycle runs on the model estimator's path: Example I's 29 x 29 = 841 ground sensors
as one ReadingBatch per sensor period (the simulated world's fast path), and the same readings
as a list of Reading objects (the service's path, after the ingest). Prints milliseconds per
call (median of repeats, each over many calls). Optional: --profile prints a cProfile table.

    python bench/sensor_checks.py [--calls 200] [--repeats 5] [--profile]
"""

from __future__ import annotations

import argparse
import cProfile
import pstats
import time
from pathlib import Path

import numpy as np

from cropduster.config import load_mission
from cropduster.sensors import Reading, ReadingBatch, ReadingValidator

ROOT = Path(__file__).resolve().parents[1]


def batches(calls: int) -> tuple[object, list[ReadingBatch]]:
    m = load_mission(ROOT / "missions" / "paper-example-1.toml")
    pos = np.asarray(m.sensors.positions_m, dtype=float)
    ids = tuple(range(len(pos)))
    rng = np.random.default_rng(0)
    period = float(m.sensors.period_s)
    out = [ReadingBatch((k + 1) * period, ids, pos, rng.uniform(0.0, 2.0, len(pos))) for k in range(calls)]
    return m, out


def per_call_ms(m, items: list, repeats: int) -> float:
    times = []
    for _ in range(repeats):
        v = ReadingValidator(m)
        t0 = time.perf_counter()
        for b in items:
            v.check(b, t_s=b[0].t if isinstance(b, list) else b.t)
        times.append((time.perf_counter() - t0) / len(items) * 1e3)
        assert v.counts["accepted"] == sum(len(b) for b in items), v.counts
    return float(np.median(times))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--calls", type=int, default=200)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--profile", action="store_true")
    a = ap.parse_args()
    m, bs = batches(a.calls)
    lists = [list(b) for b in bs[: max(1, a.calls // 4)]]
    assert all(type(r) is Reading for r in lists[0])
    n = len(bs[0])
    print(f"ReadingValidator.check, {n} sensors per call (ms per call, median of {a.repeats})")
    print(f"  ReadingBatch          {per_call_ms(m, bs, a.repeats):8.3f}")
    print(f"  list of Reading       {per_call_ms(m, lists, a.repeats):8.3f}")
    if a.profile:
        v = ReadingValidator(m)
        prof = cProfile.Profile()
        prof.enable()
        for b in bs:
            v.check(b, t_s=b.t)
        prof.disable()
        pstats.Stats(prof).sort_stats("tottime").print_stats(15)


if __name__ == "__main__":
    main()
