"""`cropduster demo`: the whole product on one machine, on loopback.

Starts the emulator (`python -m sim`, a separate process) hosting the world of
missions/demo-field.toml (4 spray drones, the spray-drone parameters, a short EKF boot, sensors
over UDP to the planner), flies the whole mission with the planner service, stops the emulator,
and writes the run directory with the world's truth added to summary.json: `t`, `amount_truth`,
`amount_estimate`, `final_over_peak` (of the truth amount) and `uncontrolled_final_over_peak`
(the same world without control, stepped in-process over the same truth-time window), replaces
the service's snapshots.png by the truth above the estimate, and prints one screen of results
(`summary_screen`: pest amount, estimate error, readings by verdict, command lag against
vehicles.link_timeout_s with a WARNING beyond it; the exit code stays 0: the run completed).

Clocks: the world starts with the emulator, the mission clock when every drone answered; the
offset between them is the one the reading validator measured (sensor clock - mission clock).
"""

from __future__ import annotations

import argparse
import asyncio
import csv
import json
import os
import re
import signal
import subprocess
import sys
import time
from collections import Counter
from pathlib import Path
from typing import Any

import numpy as np

from cropduster.errors import CropdusterError, LinkError

__all__ = [
    "DEMO_MISSION",
    "configure",
    "run",
    "uncontrolled_amounts",
    "truth_summary",
    "reading_verdicts",
    "summary_screen",
    "truth_at",
    "truth_snapshots",
]

DEMO_MISSION = Path(__file__).resolve().parents[2] / "missions" / "demo-field.toml"  # the repository's
DEFAULT_SPEEDUP = 10.0
BOOT_S = 5.0  # simulated seconds to a usable EKF (SITL needs ~41; the demo does not wait)
_READY = re.compile(r"vehicle (\d+) sysid (\d+) (tcp:\S+)")


def configure(p: argparse.ArgumentParser) -> None:
    """The options of `cropduster demo`."""
    from cropduster.cli.fly import positive

    p.add_argument(
        "--out", type=Path, default=Path("demo-run"), metavar="DIR", help="run directory (default ./demo-run)"
    )
    p.add_argument(
        "--speedup",
        type=positive("--speedup"),
        default=DEFAULT_SPEEDUP,
        metavar="S",
        help=f"simulated seconds per wall second (default {DEFAULT_SPEEDUP:g})",
    )
    p.add_argument(
        "--no-guard", action="store_true", help="fly without the on-board pump guard (as fly --no-guard)"
    )
    p.add_argument("--mission", type=Path, default=DEMO_MISSION, help=argparse.SUPPRESS)


def _free_udp_port() -> int:
    """A UDP port on 127.0.0.1 that is free now, for the emulator's sensors."""
    import socket

    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def start_emulator(
    mission: Path,
    speedup: float,
    sensors_port: int,
    log_dir: Path,
    timeout_s: float = 60.0,
    guard: bool = True,
) -> tuple[subprocess.Popen, list[str]]:
    """The emulator process and its vehicles' connection strings (from its ready lines). With
    ``guard`` its vehicles hold the pump guard already (cropduster.onboard.install), as a crew's
    drones do; without, scripting stays off (SCR_ENABLE 0)."""
    from cropduster.config import load_mission
    from cropduster.onboard.install import preinstall
    from cropduster_sim.params import SPRAY_DRONE_PARM

    n = int(load_mission(mission).vehicles.count)
    parm = preinstall(log_dir / "vehicles", n, SPRAY_DRONE_PARM) if guard else SPRAY_DRONE_PARM

    cmd = [
        sys.executable,
        "-m",
        "cropduster_sim",
        "--mission",
        str(mission),
        "--speedup",
        str(speedup),
        "--base-port",
        "0",
        "--boot-s",
        str(BOOT_S),
        "--params",
        str(parm),
        "--workdir",
        str(log_dir / "vehicles"),
        "--sensors-out",
        f"udp:127.0.0.1:{sensors_port}",
        "--log",
        str(log_dir),
    ]
    proc = subprocess.Popen(
        cmd,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=dict(os.environ, PYTHONUNBUFFERED="1"),
    )
    conns: dict[int, str] = {}
    end = time.monotonic() + timeout_s
    out, errs = proc.stdout, proc.stderr
    if out is None or errs is None:  # both are pipes (Popen above)
        raise LinkError("the emulator's output is not readable")
    while len(conns) < n:
        line = out.readline()
        if not line:
            err = errs.read().strip().splitlines()
            raise LinkError(f"the emulator exited ({proc.wait()}): {err[-1] if err else 'no output'}")
        m = _READY.search(line)
        if m:
            conns[int(m.group(1))] = m.group(3)
        if time.monotonic() > end:
            proc.kill()
            raise LinkError(f"the emulator did not list its {n} vehicles in {timeout_s:g} s")
    return proc, [conns[i] for i in sorted(conns)]


def stop_emulator(proc: subprocess.Popen) -> int:
    """Stop the emulator by SIGINT (killed after 30 s); its exit code."""
    if proc.poll() is None:
        proc.send_signal(signal.SIGINT)
        try:
            return proc.wait(30)
        except subprocess.TimeoutExpired:
            proc.kill()
    return proc.wait()


def uncontrolled_amounts(mission, t_truth_s: np.ndarray) -> np.ndarray:
    """The truth amount of the same world with no spray at all, at truth times t_truth_s."""
    from cropduster.simulation.world import TruthWorld

    w = TruthWorld(mission)
    ts, am = [w.t_s], [w.amount()]
    end = float(np.max(t_truth_s)) if len(t_truth_s) else 0.0
    while w.t_s < end - 1e-9:
        w.step()
        ts.append(w.t_s)
        am.append(w.amount())
    return np.interp(t_truth_s, ts, am)


def truth_summary(
    mission, t: list[float], amount_estimate: list[float], offset_s: float, amount_json: Path
) -> dict[str, Any]:
    """The world's truth on the planner's time axis, and the uncontrolled world's."""
    truth = json.loads(amount_json.read_text())
    tt = np.asarray(t, dtype=float) + offset_s
    amount = np.interp(tt, truth["t_s"], truth["amount"])
    base = uncontrolled_amounts(mission, tt)

    def fop(a: np.ndarray) -> float:
        return float(a[-1] / np.max(a)) if len(a) and np.max(a) > 0 else 0.0

    return {
        "t": list(map(float, t)),
        "amount_truth": amount.tolist(),
        "amount_estimate": list(map(float, amount_estimate)),
        "final_over_peak": fop(amount),
        "uncontrolled_final_over_peak": fop(base),
        "amount_uncontrolled": base.tolist(),
        "truth_offset_s": offset_s,
        "removed_by_sysid": truth.get("removed", {}),
    }


def truth_at(t_truth: np.ndarray, values: np.ndarray, t_s: float) -> np.ndarray:
    """The truth field at mission time `t_s`, linear in time between the two snapshots around it
    (the first or last snapshot outside their span)."""
    k = int(np.searchsorted(t_truth, t_s))
    if k <= 0:
        return values[0]
    if k >= len(t_truth):
        return values[-1]
    t0, t1 = float(t_truth[k - 1]), float(t_truth[k])
    w = (t_s - t0) / (t1 - t0) if t1 > t0 else 1.0
    return (1.0 - w) * values[k - 1] + w * values[k]


def truth_snapshots(svc: Any, truth_npz: Path, offset_s: float, path: Path) -> Path | None:
    """snapshots.png with the world's truth above the planner's estimate at the same six
    times (the estimate's frames, evenly picked; the emulator's truth.npz holds a snapshot every
    10 s of its own clock, so the truth is interpolated to each time: truth_at), in place of the
    service's estimate-only figure; drones and goals as at that time."""
    from cropduster import plots

    frames = svc.gridded_frames()  # the service's estimate frames (on the mission grid)
    if not frames or not truth_npz.is_file():
        return None
    with np.load(truth_npz) as z:
        t_truth, values = z["t_s"] - offset_s, z["values"]
    pick = [frames[int(round(k))] for k in np.linspace(0, len(frames) - 1, 6)]
    if values.shape[1:] != np.shape(pick[0][1]):
        return None  # not the mission's grid: keep the service's figure
    m = svc.mission
    xmin, ymin, xmax, ymax = m.field.polygon.bounds
    truth = [(float(fr[0]), truth_at(t_truth, values, float(fr[0])), fr[2], fr[3]) for fr in pick]
    return plots.plot_snapshots(
        truth,
        (xmin, xmax, ymin, ymax),
        path,
        label=plots.TRUTH,
        sensors=np.asarray(m.sensors.positions_m).reshape(-1, 2),
        estimates=[fr[1] for fr in pick],
        estimate_t=[fr[0] for fr in pick],
        field=m.field.polygon,
        no_spray=m.field.no_spray,
        note="the truth interpolated in time between the world's 10 s snapshots",
    )


def reading_verdicts(readings_csv: Path) -> Counter[str]:
    """How many rows of a run's readings.csv were accepted and rejected by each reason
    (`accepted`, `outside`, `negative`, ..., every `malformed: ...` as `malformed`)."""
    verdicts: Counter[str] = Counter()
    if not readings_csv.is_file():
        return verdicts
    with open(readings_csv, newline="") as fh:
        for row in csv.DictReader(fh):
            why = row.get("reason") or ""
            verdicts["accepted" if row.get("status") == "accepted" else why.split(":")[0]] += 1
    return verdicts


def _fop(a: list[float]) -> tuple[float, float, float]:
    """(peak, final, final / peak) of an amount series (zeros when empty)."""
    peak = max(a, default=0.0)
    final = a[-1] if a else 0.0
    return peak, final, (final / peak if peak > 0 else 0.0)


def summary_screen(
    s: dict[str, Any],
    verdicts: Counter[str],
    *,
    drones: int,
    wall_s: float,
    errors: int,
    link_timeout_s: float,
    start_s: float,
    out: Path,
) -> str:
    """The demo's closing screen from its summary.json `s` and readings.csv verdicts: the pest
    amount flown vs without control, the estimate's error, the readings, the command lag
    against its healthy bound (a WARNING line when its p99 exceeds vehicles.link_timeout_s)."""
    w = 44  # label column

    def row(label: str, value: str, note: str = "") -> str:
        return f"    {label:<{w}}{value:>10}{'   ' + note if note else ''}"

    lines = [
        f"cropduster demo: {s['mission']}, {drones} drones, {s['t_end_s']:.0f} s flown in "
        f"{wall_s:.0f} s wall (stopped by {s['stopped_by']})",
        "",
        f"  {'pest amount (model units)':<{w + 2}}{'peak':>10}{'final':>10}{'final/peak':>12}",
    ]
    for label, key in (
        ("flown (the world's truth)", "amount_truth"),
        ("the same world without control", "amount_uncontrolled"),
        ("flown (the planner's estimate)", "amount_estimate"),
    ):
        peak, final, ratio = _fop(s[key])
        lines.append(f"    {label:<{w}}{peak:>10.3g}{final:>10.3g}{ratio:>12.3f}")
    t = np.asarray(s["t"], dtype=float)
    est, truth = np.asarray(s["amount_estimate"], float), np.asarray(s["amount_truth"], float)
    keep = (t >= start_s) & (truth > 0)
    if keep.any():
        rel = 100 * np.abs(est[keep] - truth[keep]) / truth[keep]
        k = int(np.argmax(rel))
        lines += [
            f"  estimate error |estimate - truth| / truth from t = {start_s:g} s (control on)",
            row("median error", f"{np.median(rel):.1f} %"),
            row("worst error", f"{rel[k]:.1f} %", f"at t = {t[keep][k]:.0f} s"),
        ]
    verdicts = Counter(verdicts)
    accepted = verdicts.pop("accepted", 0)
    rejected = sorted(verdicts.items(), key=lambda kv: (-kv[1], kv[0]))
    unread = int(s["readings_received"]) - accepted - sum(verdicts.values())
    lines += [
        "",
        f"  {'readings received':<{w + 2}}{s['readings_received']:>10}",
        row("accepted", str(accepted)),
    ]
    lines += [row(f"rejected: {why}", str(n)) for why, n in rejected] or [row("rejected", "0")]
    if unread:
        lines.append(row("arrived after the last tick (not read)", str(unread)))
    lines.append(
        f"  {'sensor samples that never arrived':<{w + 2}}{s['readings_missed']:>10}"
        "   gaps in a sensor's sequence"
    )
    lag = s["lag_s"]
    lines += [
        "",
        f"  command lag behind the mission clock ({s['ticks']} ticks)",
        row("median lag", f"{lag['median']:.2f} s"),
        row("p99 lag", f"{lag['p99']:.2f} s"),
        row("max lag", f"{lag['max']:.2f} s"),
        row("healthy: below vehicles.link_timeout_s", f"{link_timeout_s:.2f} s"),
    ]
    if lag["p99"] > link_timeout_s:
        lines += [
            f"  WARNING: command lag p99 {lag['p99']:.2f} s exceeds vehicles.link_timeout_s "
            f"= {link_timeout_s:g} s:",
            "           the run completed, but the planner fell behind and its commands reached",
            "           the drones late (an overloaded machine? a lower --speedup helps)",
        ]
    lines += [
        "",
        f"  link/vehicle errors: {errors}",
        f"  run directory: {out} (summary.json, decisions.jsonl, readings.csv, vehicle-*.tlog, "
        "figures, emulator/)",
    ]
    return "\n".join(lines)


def run(args: argparse.Namespace) -> int:
    """Emulator up, the whole mission flown with a progress line, the closing screen printed."""
    from cropduster.cli.progress import ProgressLine, progress_starter
    from cropduster.cli.running import fly_with
    from cropduster.config import load_mission
    from cropduster.sensors.ingest import SensorSpec
    from cropduster.service.options import ServiceConfig

    mission = load_mission(args.mission)
    out: Path = args.out
    out.mkdir(parents=True, exist_ok=True)
    port = _free_udp_port()
    t0 = time.monotonic()
    proc, conns = start_emulator(args.mission, args.speedup, port, out / "emulator", guard=not args.no_guard)
    try:
        cfg = ServiceConfig(
            mission=mission,
            vehicles=tuple(conns),
            out=out,
            sensors=SensorSpec("udp", "127.0.0.1", port),
            speedup=args.speedup,
            guard=not args.no_guard,
        )
        print(
            f"cropduster demo: emulator up ({len(conns)} drones), flying {mission.name} "
            f"({float(mission.run.t_end_s):g} s at speedup {args.speedup:g}) -> {out}",
            flush=True,
        )
        svc = asyncio.run(fly_with(cfg, [progress_starter(ProgressLine())]))
    finally:
        code = stop_emulator(proc)
    if code not in (0, None):
        raise CropdusterError(f"the emulator exited with {code}")
    s = svc.summary()
    offset = svc.validator.offset_s or 0.0
    s.update(
        truth_summary(
            mission, svc.series["t"], svc.series["amount_estimate"], offset, out / "emulator" / "amount.json"
        )
    )
    svc.run.summary(s)
    svc.write_figures(
        extra_amounts=[
            ("truth", s["t"], s["amount_truth"]),
            ("truth, no control", s["t"], s["amount_uncontrolled"]),
        ]
    )
    if "snapshots.png" in mission.run.outputs:
        truth_snapshots(svc, out / "emulator" / "truth.npz", offset, out / "snapshots.png")
    errors = sum(len(d.errors) for d in svc.drones)
    print(
        summary_screen(
            s,
            reading_verdicts(out / "readings.csv"),
            drones=len(conns),
            wall_s=time.monotonic() - t0,
            errors=errors,
            link_timeout_s=float(mission.vehicles.link_timeout_s),
            start_s=float(mission.control.start_s),
            out=out,
        ),
        flush=True,
    )
    from cropduster.cli.fly import exit_code

    return exit_code(s)  # as fly's: a speedup mismatch or an unconfirmed pump-off is not 0
