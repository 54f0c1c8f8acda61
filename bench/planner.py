"""Benchmark one Controller cycle (issue 10): density update for one sensor period, CVT goals,
spray law, virtual dynamics and the safety layer, for 4 / 16 / 64 drones on 29^2 / 129^2 /
257^2 grids (Example I's field, 29 x 29 sensors, drones spread over the field).

Prints median and p99 per cycle (a goal update every cycle: the worst case). Usage:
python bench/planner.py [--estimator readings|model] [--cycles 60]. No assertions; the
setpoint encoding is the links' (cropduster/link) and is not in these figures.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

from cropduster.config import load_mission
from cropduster.control import Controller
from cropduster.inprocess import InProcessTeam
from cropduster.world import TruthWorld

ROOT = Path(__file__).resolve().parents[1]


def cycle_times(drones: int, n: int, estimator: str, cycles: int) -> np.ndarray:
    rng = np.random.default_rng(0)
    init = rng.uniform(0.05, 0.95, (drones, 2)).round(4).tolist()
    m = load_mission(ROOT / "missions" / "paper-example-1.toml", overrides=(
        f"model.nx={n - 1}", f"model.ny={n - 1}", f"vehicles.count={drones}",
        f"vehicles.initial_m={init}", f"control.estimator={estimator!r}",
        "control.start_t=0.0", "control.goal_period=0.002", "sensors.period_s=0.002"))
    world, team = TruthWorld(m), InProcessTeam(m)
    ctrl = Controller(m)
    dt_s = float(m.model.dt) * float(m.field.time_scale_s)
    out = []
    for _ in range(cycles):
        t = world.t_s
        obs = team.observe(t, world.sample(team.positions_m))
        t0 = time.perf_counter()
        cmd = ctrl.step(t, obs)
        out.append(time.perf_counter() - t0)
        world.step(team.positions_m, cmd.rates)
        team.apply(t, cmd, dt_s, float(m.model.dt))
    return np.array(out[3:]) * 1e3  # ms, after warm-up


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--estimator", default="readings", choices=("readings", "model"))
    ap.add_argument("--cycles", type=int, default=60)
    args = ap.parse_args()
    print(f"controller cycle, density = {args.estimator} (ms)")
    print(f"{'drones':>6s} {'grid':>6s} {'median':>8s} {'p99':>8s}")
    for drones in (4, 16, 64):
        for n in (29, 129, 257):
            ms = cycle_times(drones, n, args.estimator, args.cycles)
            print(f"{drones:6d} {n:4d}^2 {np.median(ms):8.2f} {np.percentile(ms, 99):8.2f}",
                  flush=True)


if __name__ == "__main__":
    main()
