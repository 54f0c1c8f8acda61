"""`cropduster demo`: the whole product on one machine, on loopback.

Starts the emulator (`python -m sim`, a separate process) hosting the world of
missions/demo-field.toml (4 spray drones, the spray-drone parameters, a short EKF boot, sensors
over UDP to the planner), flies the whole mission with the planner service, stops the emulator,
and writes the run directory with the world's truth added to summary.json: `t`, `amount_truth`,
`amount_estimate`, `final_over_peak` (of the truth amount) and `uncontrolled_final_over_peak`
(the same world without control, stepped in-process over the same truth-time window).

Clocks: the world starts with the emulator, the mission clock when every drone answered; the
offset between them is the one the reading validator measured (sensor clock - mission clock).
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

from cropduster.errors import CropdusterError, LinkError

__all__ = ["DEMO_MISSION", "configure", "run", "uncontrolled_amounts", "truth_summary"]

DEMO_MISSION = Path(__file__).resolve().parent.parent / "missions" / "demo-field.toml"
DEFAULT_SPEEDUP = 10.0
BOOT_S = 5.0  # simulated seconds to a usable EKF (SITL needs ~41; the demo does not wait)
_READY = re.compile(r"vehicle (\d+) sysid (\d+) (tcp:\S+)")


def configure(p: argparse.ArgumentParser) -> None:
    from cropduster.service_cli import positive

    p.add_argument("--out", type=Path, default=Path("demo-run"), metavar="DIR",
                   help="run directory (default ./demo-run)")
    p.add_argument("--speedup", type=positive("--speedup"), default=DEFAULT_SPEEDUP, metavar="S",
                   help=f"simulated seconds per wall second (default {DEFAULT_SPEEDUP:g})")
    p.add_argument("--mission", type=Path, default=DEMO_MISSION, help=argparse.SUPPRESS)


def _free_udp_port() -> int:
    import socket

    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def start_emulator(mission: Path, speedup: float, sensors_port: int, log_dir: Path,
                   timeout_s: float = 60.0) -> tuple[subprocess.Popen, list[str]]:
    """The emulator process and its vehicles' connection strings (from its ready lines)."""
    from sim.params import SPRAY_DRONE_PARM

    cmd = [sys.executable, "-m", "sim", "--mission", str(mission), "--speedup", str(speedup),
           "--base-port", "0", "--boot-s", str(BOOT_S), "--params", str(SPRAY_DRONE_PARM),
           "--sensors-out", f"udp:127.0.0.1:{sensors_port}", "--log", str(log_dir)]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env=dict(os.environ, PYTHONUNBUFFERED="1"))
    conns: dict[int, str] = {}
    end = time.monotonic() + timeout_s
    from cropduster.config import load_mission

    n = int(load_mission(mission).vehicles.count)
    while len(conns) < n:
        line = proc.stdout.readline()
        if not line:
            err = proc.stderr.read().strip().splitlines()
            raise LinkError(f"the emulator exited ({proc.wait()}): {err[-1] if err else 'no output'}")
        m = _READY.search(line)
        if m:
            conns[int(m.group(1))] = m.group(3)
        if time.monotonic() > end:
            proc.kill()
            raise LinkError(f"the emulator did not list its {n} vehicles in {timeout_s:g} s")
    return proc, [conns[i] for i in sorted(conns)]


def stop_emulator(proc: subprocess.Popen) -> int:
    if proc.poll() is None:
        proc.send_signal(signal.SIGINT)
        try:
            return proc.wait(30)
        except subprocess.TimeoutExpired:
            proc.kill()
    return proc.wait()


def uncontrolled_amounts(mission, t_truth_s: np.ndarray) -> np.ndarray:
    """The truth amount of the same world with no spray at all, at truth times t_truth_s."""
    from cropduster.world import TruthWorld

    w = TruthWorld(mission)
    ts, am = [w.t_s], [w.amount()]
    end = float(np.max(t_truth_s)) if len(t_truth_s) else 0.0
    while w.t_s < end - 1e-9:
        w.step()
        ts.append(w.t_s)
        am.append(w.amount())
    return np.interp(t_truth_s, ts, am)


def truth_summary(mission, t: list[float], amount_estimate: list[float], offset_s: float,
                  amount_json: Path) -> dict[str, Any]:
    """The world's truth on the planner's time axis, and the uncontrolled world's."""
    truth = json.loads(amount_json.read_text())
    tt = np.asarray(t, dtype=float) + offset_s
    amount = np.interp(tt, truth["t_s"], truth["amount"])
    base = uncontrolled_amounts(mission, tt)

    def fop(a: np.ndarray) -> float:
        return float(a[-1] / np.max(a)) if len(a) and np.max(a) > 0 else 0.0

    return {"t": list(map(float, t)), "amount_truth": amount.tolist(),
            "amount_estimate": list(map(float, amount_estimate)),
            "final_over_peak": fop(amount), "uncontrolled_final_over_peak": fop(base),
            "amount_uncontrolled": base.tolist(), "truth_offset_s": offset_s,
            "removed_by_sysid": truth.get("removed", {})}


def run(args: argparse.Namespace) -> int:
    from cropduster.config import load_mission
    from cropduster.ingest import SensorSpec
    from cropduster.service import ServiceConfig, fly

    mission = load_mission(args.mission)
    out: Path = args.out
    out.mkdir(parents=True, exist_ok=True)
    port = _free_udp_port()
    t0 = time.monotonic()
    proc, conns = start_emulator(args.mission, args.speedup, port, out / "emulator")
    try:
        cfg = ServiceConfig(mission=mission, vehicles=tuple(conns), out=out,
                            sensors=SensorSpec("udp", "127.0.0.1", port), speedup=args.speedup)
        print(f"cropduster demo: emulator up ({len(conns)} drones), flying {mission.name} "
              f"({float(mission.run.t_end_s):g} s at speedup {args.speedup:g}) -> {out}", flush=True)
        svc = asyncio.run(fly(cfg))
    finally:
        code = stop_emulator(proc)
    if code not in (0, None):
        raise CropdusterError(f"the emulator exited with {code}")
    s = svc.summary()
    offset = svc.validator.offset_s or 0.0
    s.update(truth_summary(mission, svc.series["t"], svc.series["amount_estimate"], offset,
                           out / "emulator" / "amount.json"))
    svc.run.summary(s)
    svc.write_figures(extra_amounts=[("truth", s["t"], s["amount_truth"]),
                                     ("truth, no control", s["t"], s["amount_uncontrolled"])])
    ev = sum(len(d.errors) for d in svc.drones)
    print(f"""cropduster demo: {mission.name}, {len(conns)} drones, {s['t_end_s']:.0f} s flown in \
{time.monotonic() - t0:.0f} s wall
  pest amount (truth): peak {max(s['amount_truth'], default=0):.3g}, final \
{s['amount_truth'][-1] if s['amount_truth'] else 0:.3g}
  final / peak: {s['final_over_peak']:.3f} flown, {s['uncontrolled_final_over_peak']:.3f} without \
control
  readings: {s['readings']}, queue overflow {s['queue_overflow']}, never arrived \
{s['readings_missed']}
  ticks {s['ticks']}, command lag behind the mission clock: median {s['lag_s']['median']:.2f} s, \
p99 {s['lag_s']['p99']:.2f} s; link/vehicle errors {ev}
  run directory: {out} (summary.json, decisions.jsonl, readings.csv, vehicle-*.tlog, figures, \
emulator/)""", flush=True)
    return 0
