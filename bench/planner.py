"""Benchmark the planner. Prints tables; no assertions.

1. One Controller cycle: density update for one sensor period, CVT goals, spray law, virtual
   dynamics, the safety layer, and the setpoint encoding (one SET_POSITION_TARGET_GLOBAL_INT
   per drone: field metres -> WGS84 -> packed MAVLink 2 frame, as the ArduPilot link sends), for
   4 / 16 / 64 drones on 29^2 / 129^2 / 257^2 grids (Example I's field, 29 x 29 sensors, drones
   spread over the field); median and p99, a goal update every cycle (the worst case).
2. End to end (`--e2e`): 16 drones in the emulator (its own process, the demo field's world,
   sensors over UDP) and `cropduster fly` (its own process, density `--estimator`) at increasing
   speedups; how far the commands fall behind the mission clock (the tick's lag, summary.json),
   the planner process's CPU seconds per mission second (what the lag becomes on a shared,
   loaded machine: the planner falls behind once its share of a core is below that figure x the
   speedup), and the highest speedup sustained (lag p99 within the link timeout,
   vehicles.link_timeout_s = 1 s).

Usage: python bench/planner.py [--estimator readings|model] [--cycles 60] [--drones 4,16,64]
[--grids 29,129,257] [--e2e] [--e2e-only] [--speedups 5,10,20,40] [--duration 120]
With --e2e-only, --drones is the team sizes flown end to end (each at every speedup); with --e2e
both tables, the flights take 16 drones unless --e2e-drones says otherwise. The flights print
the planner's CPU seconds per drone per mission second too (its cost as the team grows).
"""

from __future__ import annotations

import argparse
import os
import time
from pathlib import Path

import numpy as np

from cropduster.config import load_mission
from cropduster.control import Controller
from cropduster.simulation.vehicles import InProcessTeam
from cropduster.simulation.world import TruthWorld

ROOT = Path(__file__).resolve().parents[1]


def cycle_times(drones: int, n: int, estimator: str, cycles: int) -> np.ndarray:
    rng = np.random.default_rng(0)
    init = rng.uniform(0.05, 0.95, (drones, 2)).round(4).tolist()
    m = load_mission(
        ROOT / "missions" / "paper-example-1.toml",
        overrides=(
            f"model.nx={n - 1}",
            f"model.ny={n - 1}",
            f"vehicles.count={drones}",
            f"vehicles.initial_m={init}",
            f"control.estimator={estimator!r}",
            "control.start_s=0.0",
            "control.goal_period_s=0.002",
            "sensors.period_s=0.002",
        ),
    )
    world, team = TruthWorld(m), InProcessTeam(m)
    ctrl = Controller(m)
    encode = setpoint_encoder()
    dt_s = float(m.model.dt) * float(m.field.time_scale_s)
    out = []
    for _ in range(cycles):
        t = world.t_s
        obs = team.observe(t, world.sample(team.positions_m))
        t0, c0 = time.perf_counter(), time.process_time()
        cmd = ctrl.step(t, obs)
        encode(cmd)
        out.append((time.perf_counter() - t0, time.process_time() - c0))
        world.step(team.positions_m, cmd.rates)
        team.apply(t, cmd, dt_s, float(m.model.dt))
    return np.array(out[3:]) * 1e3  # ms (wall, process CPU), after warm-up


def setpoint_encoder():
    """What the ArduPilot link does per drone per setpoint: ENU -> WGS84 and one packed frame."""
    from cropduster.geo import GeoOrigin, degE7
    from cropduster.link.codec import mavlink as M
    from cropduster.link.codec import new_mavlink

    mav, origin = new_mavlink(255, 190), GeoOrigin(41.98702, -93.63125, 300.0)

    def encode(cmd) -> int:
        size = 0
        for (x, y), (vx, vy) in zip(
            cmd.setpoints_m.tolist(), cmd.setpoint_velocities_m_s.tolist(), strict=True
        ):
            lat, lon, _ = origin.to_geodetic(x, y, 0.0)
            msg = M.MAVLink_set_position_target_global_int_message(
                0, 1, 1, 6, 3520, degE7(lat), degE7(lon), 4.0, vy, vx, 0.0, 0, 0, 0, 0, 0
            )
            size += len(msg.pack(mav))
        return size

    return encode


def e2e_mission(tmp: Path, drones: int, duration: float, estimator: str | None = None) -> Path:
    """The demo field with `drones` drones along its south edge, `duration` seconds long (and
    the density `estimator`, if given)."""
    text = (ROOT / "missions" / "demo-field.toml").read_text()
    init = [[round(15.0 + 170.0 * i / max(drones - 1, 1), 2), 10.0] for i in range(drones)]
    geo = (ROOT / "missions" / "fields" / "demo-field.geojson").as_posix()
    out = []
    for line in text.splitlines():
        key = line.split("=")[0].strip()
        if key == "file" and '"' in line:  # the mission's side files, from its own folder
            rel = line.split('"')[1]
            line = f'file = "{(ROOT / "missions" / rel).as_posix()}"'
            out.append(line)
            continue
        if key == "count":
            line = f"count = {drones}"
        elif key == "initial_m":
            line = f"initial_m = {init}"
        elif key == "t_end_s":
            line = f"t_end_s = {duration}"
        elif key == "geojson":
            line = f'geojson = "{geo}"'
        elif key == "outputs":
            line = 'outputs = ["summary.json"]'
        elif key == "estimator" and estimator is not None:
            line = f'estimator = "{estimator}"'
        out.append(line)
    p = tmp / f"bench-{drones}.toml"
    p.write_text("\n".join(out) + "\n")
    return p


def e2e(drones: int, speedup: float, duration: float, estimator: str | None = None) -> dict:
    """One flight: emulator process + `cropduster fly` process; the planner's summary, its wall
    time and the CPU seconds the planner process used (a figure the machine's load moves less
    than the lag)."""
    import json
    import resource
    import socket
    import subprocess
    import sys
    import tempfile

    from cropduster.cli.demo import start_emulator, start_world_clock, stop_emulator

    with tempfile.TemporaryDirectory() as d:
        tmp = Path(d)
        mp = e2e_mission(tmp, drones, duration, estimator)
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            s.bind(("127.0.0.1", 0))
            port = s.getsockname()[1]
        proc, conns = start_emulator(mp, speedup, port, tmp / "emu")
        start_world_clock(proc, time.monotonic())  # its world runs from now, as the flight's
        try:
            cmd = [
                sys.executable,
                "-m",
                "cropduster",
                "fly",
                str(mp),
                "--sensors",
                f"udp:127.0.0.1:{port}",
                "--out",
                str(tmp / "run"),
                "--speedup",
                str(speedup),
            ]
            for c in conns:
                cmd += ["--vehicle", c]
            t0, ru0 = time.monotonic(), resource.getrusage(resource.RUSAGE_CHILDREN)
            r = subprocess.run(cmd, capture_output=True, text=True, timeout=600 + 2 * duration)
            wall, ru1 = time.monotonic() - t0, resource.getrusage(resource.RUSAGE_CHILDREN)
            cpu = (ru1.ru_utime - ru0.ru_utime) + (ru1.ru_stime - ru0.ru_stime)  # the planner's
        finally:
            stop_emulator(proc)
        if r.returncode != 0:
            return {"error": r.stderr.strip().splitlines()[-1:]}
        s = json.loads((tmp / "run" / "summary.json").read_text())
        s["wall_s"], s["cpu_s"] = wall, cpu
        return s


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--estimator", default="readings", choices=("readings", "model"))
    ap.add_argument("--cycles", type=int, default=60)
    ap.add_argument("--drones", default="4,16,64", help="team sizes of the cycle table")
    ap.add_argument("--grids", default="29,129,257", help="grid node counts n (n x n)")
    ap.add_argument("--e2e", action="store_true", help="also the 16-drone end-to-end flights")
    ap.add_argument("--e2e-only", action="store_true")
    ap.add_argument("--speedups", default="5,10,20,40")
    ap.add_argument("--duration", type=float, default=120.0, help="mission seconds per flight")
    ap.add_argument("--e2e-drones", default=None, help="team sizes flown with --e2e (default 16)")
    args = ap.parse_args()
    if not args.e2e_only:
        cycles(args)
    if args.e2e or args.e2e_only:
        teams = args.drones if args.e2e_only else (args.e2e_drones or "16")
        for drones in (int(x) for x in teams.split(",")):
            flights(drones, args)


def flights(drones: int, args) -> None:
    """The end-to-end table for one team size: lag, readings and the planner's CPU."""
    print(
        f"\nend to end, {drones} drones (demo field, density = {args.estimator}, "
        f"{args.duration:g} mission s), lag of the tick behind the mission clock (s); planner CPU "
        "s per mission s, and per drone per mission s (ms); load average before each flight"
    )
    print(
        f"{'speedup':>7s} {'median':>8s} {'p99':>8s} {'max':>8s} {'ticks':>6s} "
        f"{'readings':>9s} {'overflow':>8s} {'ready':>5s} {'cpu/s':>6s} {'ms/drone/s':>10s} {'load':>5s}"
    )
    best = None
    for sp in (float(x) for x in args.speedups.split(",")):
        load = os.getloadavg()[0]
        s = e2e(drones, sp, args.duration, args.estimator)
        if "error" in s:
            print(f"{sp:7g} error: {s['error']}")
            continue
        lag = s["lag_s"]
        ready = sum(v["ready"] for v in s["vehicles"])
        per_s = s["cpu_s"] / args.duration
        print(
            f"{sp:7g} {lag['median']:8.3f} {lag['p99']:8.3f} {lag['max']:8.3f} "
            f"{s['ticks']:6d} {s['readings'].get('accepted', 0):9d} "
            f"{s['queue_overflow']:8d} {ready:5d} {per_s:6.3f} {1e3 * per_s / drones:10.3f} {load:5.1f}",
            flush=True,
        )
        if lag["p99"] <= 1.0 and ready == drones:
            best = sp
    print(f"highest speedup sustained (lag p99 <= 1 s, all {drones} flying): {best}")


def cycles(args) -> None:
    print(
        f"controller cycle + setpoint encoding, density = {args.estimator} (ms; wall, and the "
        "process CPU time, which a loaded machine inflates less)"
    )
    print("(the wall figures carry the machine's scheduling: load is the 1-min load average before each row)")
    print(
        f"{'drones':>6s} {'grid':>6s} {'median':>8s} {'p99':>8s} {'cpu med':>8s} {'cpu p99':>8s} {'load':>5s}"
    )
    for drones in (int(x) for x in args.drones.split(",")):
        for n in (int(x) for x in args.grids.split(",")):
            load = os.getloadavg()[0]
            ms = cycle_times(drones, n, args.estimator, args.cycles)
            wall, cpu = ms[:, 0], ms[:, 1]
            print(
                f"{drones:6d} {n:4d}^2 {np.median(wall):8.2f} {np.percentile(wall, 99):8.2f} "
                f"{np.median(cpu):8.2f} {np.percentile(cpu, 99):8.2f} {load:5.1f}",
                flush=True,
            )


if __name__ == "__main__":
    main()
