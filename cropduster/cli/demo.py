"""`cropduster demo`: the whole product on one machine, on loopback.

Starts the emulator (`python -m cropduster_sim`, a separate process) hosting the world of
missions/demo-field.toml (4 spray drones, the spray-drone parameters, the EKF usable at once,
sensors over UDP to the planner), flies the whole mission with the planner service, stops the emulator,
and writes the run directory with the world's truth added to summary.json: `t`, `amount_truth`,
`amount_estimate`, `final_over_peak` (of the truth amount) and `uncontrolled_final_over_peak`
(the same world without control, stepped in-process over the same truth-time window), replaces
the service's snapshots.png by the truth above the estimate, and prints one screen of results
(`summary_screen`: pest amount, estimate error, readings by verdict, command lag against
vehicles.link_timeout_s with a WARNING beyond it; the exit code stays 0: the run completed).

With --sitl PATH [--drones N] the drones are ArduCopter SITL instances (cropduster.cli.sitl)
and the world is `cropduster world` observing them (cropduster.observer); the ending is the same
(`finish`), with "autopilot: ArduCopter SITL <version>" in summary.json and on the screen;
--px4-sitl DIR does the same on PX4 SITL (cropduster.cli.demo_px4).

Clocks: the mission clock starts when every drone answered and its pump guard is prepared. The
emulator's world is held at its time 0 until then: the planner's mission time 0, as a
time.monotonic() stamp, goes to the emulator's stdin (`--world-start stdin`, sim/world.py), so
truth time is mission time whatever the preparation took, and a run with the guard meets the
same pest at the same mission time as one without. With SITL the world runs on the first
drone's boot clock and the offset is the one the reading validator measured (sensor clock -
mission clock).
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import json
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

from cropduster.cli.args import out_dir, out_dir_problem
from cropduster.cli.demo_report import reading_verdicts, summary_screen, truth_snapshots, truth_summary
from cropduster.errors import ConfigError, CropdusterError, LinkError

__all__ = ["DEMO_MISSION", "configure", "run"]

DEMO_MISSION = Path(__file__).resolve().parents[2] / "missions" / "demo-field.toml"  # the repository's
DEFAULT_SPEEDUP = 10.0
SITL_SPEEDUP = 5.0  # 3 SITL instances, the planner and the world hold it on 2 cores
SITL_EKF_TIMEOUT_S = 300.0  # mission seconds: SITL's EKF needs ~41 s, a loaded machine more
# Simulated seconds from the planner's connection to a usable EKF (SITL: ~41): none, as a crew's
# drones powered on beforehand are ready when the planner connects. A wait here would overlap the
# guard's preparation (before the mission clock) in one run and follow the mission clock in the
# other: the team would take off at different mission times with and without the guard.
BOOT_S = 0.0
_READY = re.compile(r"vehicle (\d+) sysid (\d+) (tcp:\S+)")


def configure(p: argparse.ArgumentParser) -> None:
    """The options of `cropduster demo`."""
    from cropduster.cli.fly import positive
    from cropduster.cli.live import add_web_arguments

    add_web_arguments(p)

    p.add_argument(
        "--out",
        type=out_dir,
        default=Path("demo-run"),
        metavar="DIR",
        help="run directory (default ./demo-run)",
    )
    p.add_argument(
        "--speedup",
        type=positive("--speedup"),
        default=None,
        metavar="S",
        help=f"simulated seconds per wall second (default {DEFAULT_SPEEDUP:g}; {SITL_SPEEDUP:g} with --sitl)",
    )
    p.add_argument(
        "--no-guard", action="store_true", help="fly without the on-board pump guard (as fly --no-guard)"
    )
    p.add_argument("--mission", type=Path, default=DEMO_MISSION, help=argparse.SUPPRESS)
    p.add_argument(
        "--set",
        dest="overrides",
        action="append",
        default=[],
        metavar="KEY.PATH=VALUE",
        help="override a value of the demo mission (repeatable), e.g. --set run.t_end_s=120",
    )
    p.add_argument(
        "--sitl",
        type=Path,
        default=None,
        metavar="PATH",
        help="fly ArduCopter SITL (this arducopter binary) instead of the emulator, "
        "the world observing it (cropduster world)",
    )
    p.add_argument(
        "--px4-sitl",
        type=Path,
        default=None,
        metavar="DIR",
        help="fly PX4 SITL (this folder: bin/px4, etc/; the SIH quadrotor) instead of the "
        "emulator, the world observing it (cropduster world)",
    )
    p.add_argument(
        "--drones",
        type=_drones,
        default=None,
        metavar="N",
        help="fly the mission's first N drones (default: all of them)",
    )


def _drones(text: str) -> int:
    """--drones: a whole number >= 1."""
    try:
        n = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"--drones = {text!r}: not an integer") from None
    if n < 1:
        raise argparse.ArgumentTypeError(f"--drones = {text!r}: must be at least 1")
    return n


def drone_overrides(mission_path: Path, n: int | None) -> tuple[str, ...]:
    """--set overrides flying the mission's first n drones (none when n is None)."""
    from cropduster.config import load_mission

    if n is None:
        return ()
    starts = [list(map(float, p)) for p in load_mission(mission_path).vehicles.initial_m]
    if n > len(starts):
        raise ConfigError("--drones", n, f"the mission has {len(starts)} drones (vehicles.initial_m)")
    return (f"vehicles.count={n}", f"vehicles.initial_m={json.dumps(starts[:n])}")


def free_udp_port() -> int:
    """A UDP port on 127.0.0.1 that is free now, for the emulator's sensors."""
    import socket

    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _end_with_parent() -> None:
    """In the emulator's process before it runs: SIGTERM to it when the planner dies (Linux
    PR_SET_PDEATHSIG), so that an emulator outside the terminal's process group never outlives
    a planner that was killed."""
    import ctypes

    with contextlib.suppress(OSError, AttributeError):
        ctypes.CDLL(None, use_errno=True).prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG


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
    drones do; without, scripting stays off (SCR_ENABLE 0). Its world is held at time 0 until
    `start_world_clock`."""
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
        "--world-start",
        "stdin",
    ]
    proc = subprocess.Popen(
        cmd,
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=dict(os.environ, PYTHONUNBUFFERED="1"),
        # its own process group: a terminal's Ctrl-C reaches the planner alone, which stops the
        # pumps and RTLs the team through the emulator before it ends it (stop_emulator)
        start_new_session=True,
        preexec_fn=_end_with_parent,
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


def start_world_clock(proc: subprocess.Popen[str], monotonic_s: float) -> None:
    """Start the emulator's world at the mission's time 0, a ``time.monotonic()`` stamp (the
    service's MissionClock.t0); an emulator already gone is left to its exit code."""
    from cropduster_sim.world import start_line

    if proc.stdin is not None:
        with contextlib.suppress(OSError):
            proc.stdin.write(start_line(monotonic_s))
            proc.stdin.flush()


def stop_emulator(proc: subprocess.Popen[str]) -> int:
    """Stop the emulator by SIGINT (killed after 30 s); its exit code."""
    try:
        if proc.poll() is None:
            proc.send_signal(signal.SIGINT)
            try:
                return proc.wait(30)
            except subprocess.TimeoutExpired:
                proc.kill()
        return proc.wait()
    finally:
        if proc.stdin is not None:
            with contextlib.suppress(OSError):
                proc.stdin.close()


def run(args: argparse.Namespace) -> int:
    """Emulator (or SITL with --sitl) up, the whole mission flown with a progress line, the
    closing screen printed."""
    from cropduster.cli.live import web_address, web_starter
    from cropduster.cli.progress import ProgressLine, progress_starter
    from cropduster.cli.running import fly_with
    from cropduster.config import load_mission
    from cropduster.sensors.ingest import SensorSpec
    from cropduster.service.options import ServiceConfig

    if args.px4_sitl is not None:
        from cropduster.cli.demo_px4 import run_px4_sitl

        if args.sitl is not None:
            raise ConfigError("--px4-sitl", str(args.px4_sitl), "give --sitl or --px4-sitl, not both")
        return run_px4_sitl(
            args, (*drone_overrides(args.mission, args.drones), *args.overrides), free_udp_port(), finish
        )
    if args.sitl is not None:
        args.speedup = args.speedup or SITL_SPEEDUP
        return run_sitl(args)
    args.speedup = args.speedup or DEFAULT_SPEEDUP
    web = web_address(args.web)
    out: Path = args.out
    if why := out_dir_problem(out):  # the default ./demo-run, which argparse does not check
        raise ConfigError("--out", str(out), why)
    out.mkdir(parents=True, exist_ok=True)
    mission_path: Path = args.mission
    overrides = (*drone_overrides(mission_path, args.drones), *args.overrides)
    mission = load_mission(mission_path, overrides=overrides)
    if overrides:  # the emulator reads the team and the world from its mission file
        mission_path = out / "mission.toml"
        mission_path.write_text(mission.to_toml())
    port = free_udp_port()
    t0 = time.monotonic()
    proc, conns = start_emulator(mission_path, args.speedup, port, out / "emulator", guard=not args.no_guard)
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
        starters = [progress_starter(ProgressLine())]
        if web is not None:
            starters.append(
                web_starter(
                    web,
                    args.web_token,
                    mission,
                    lambda url: print(f"cropduster demo: live map at {url}", flush=True),
                    tiles=args.web_tiles,
                )
            )
        # the world's clock starts with the mission clock (the module doc)
        svc = asyncio.run(fly_with(cfg, starters, ready=lambda svc: start_world_clock(proc, svc.clock.t0)))
    finally:
        code = stop_emulator(proc)
    if code not in (0, None):
        raise CropdusterError(f"the emulator exited with {code}")
    return finish(svc, out / "emulator", t0, offset_s=0.0)


def finish(
    svc: Any,
    truth_dir: Path,
    t0: float,
    extra: dict[str, Any] | None = None,
    offset_s: float | None = None,
) -> int:
    """The demo's ending, whoever hosted the world: its truth (truth_dir's amount.json and
    truth.npz) added to summary.json, the figures, the closing screen; the exit code.
    ``offset_s`` is truth time - mission time (None: the reading validator's measured offset)."""
    mission, out = svc.mission, svc.cfg.out
    if svc.write_error:
        from cropduster.cli.fly import disk_stop

        return disk_stop(svc.write_error)
    s = svc.summary()
    measured = svc.validator.offset_s
    offset = offset_s if offset_s is not None else (measured or 0.0)
    s["sensor_offset_s"] = measured  # what the readings said (sensor clock - mission clock)
    s.update(
        truth_summary(
            mission, svc.series["t"], svc.series["amount_estimate"], offset, truth_dir / "amount.json"
        )
    )
    s.update(extra or {})
    svc.run.summary(s)
    svc.write_figures(
        extra_amounts=[
            ("truth", s["t"], s["amount_truth"]),
            ("truth, no control", s["t"], s["amount_uncontrolled"]),
        ]
    )
    if "snapshots.png" in mission.run.outputs:
        truth_snapshots(svc, truth_dir / "truth.npz", offset, out / "snapshots.png")
    errors = sum(len(d.errors) for d in svc.drones)
    print(
        summary_screen(
            s,
            reading_verdicts(out / "readings.csv"),
            drones=len(svc.drones),
            wall_s=time.monotonic() - t0,
            errors=errors,
            link_timeout_s=float(mission.vehicles.link_timeout_s),
            start_s=float(mission.control.start_s),
            out=out,
            world_dir=truth_dir.name,
        ),
        flush=True,
    )
    from cropduster.cli.fly import exit_code
    from cropduster.record.at_end import record_at_end, record_lines  # litres and L/ha, measured

    rec, line = record_at_end(out, mission)
    print("\n".join([*(record_lines(rec) if rec is not None else []), f"  {line}"]), flush=True)

    return exit_code(s)  # as fly's: a speedup mismatch or an unconfirmed pump-off is not 0


def run_sitl(args: argparse.Namespace) -> int:
    """SITL team and world up, the mission flown, everything stopped, the screen printed."""
    from cropduster.cli.progress import ProgressLine, progress_starter
    from cropduster.cli.running import fly_with
    from cropduster.cli.sitl import SitlTeam, start_world, stop_world
    from cropduster.config import load_mission
    from cropduster.sensors.ingest import SensorSpec
    from cropduster.service.options import ServiceConfig
    from cropduster_sim.params import SPRAY_DRONE_PARM

    overrides = (*drone_overrides(args.mission, args.drones), *args.overrides)
    mission = load_mission(args.mission, overrides=overrides)
    out: Path = args.out
    if why := out_dir_problem(out):  # the default ./demo-run, which argparse does not check
        raise ConfigError("--out", str(out), why)
    out.mkdir(parents=True, exist_ok=True)
    team = SitlTeam(args.sitl, mission, out / "sitl", args.speedup, Path(SPRAY_DRONE_PARM))
    port = free_udp_port()
    t0 = time.monotonic()
    cfg = ServiceConfig(
        mission=mission,
        vehicles=tuple(team.primary()),
        out=out,
        sensors=SensorSpec("udp", "127.0.0.1", port),
        speedup=args.speedup,
        ekf_timeout_s=SITL_EKF_TIMEOUT_S,
    )
    team.start()
    world = None
    try:
        world = start_world(args.mission, overrides, team.observer(), port, args.speedup, out / "world")
        print(
            f"cropduster demo: {team.count} ArduCopter SITL instances ({args.sitl}), flying "
            f"{mission.name} ({float(mission.run.t_end_s):g} s at speedup {args.speedup:g}) "
            f"-> {out}",
            flush=True,
        )
        svc = asyncio.run(fly_with(cfg, [progress_starter(ProgressLine())]))
    finally:
        try:
            if world is not None:
                stop_world(world, out / "world")
        finally:
            failed = team.failed()
            team.stop()
    if failed:
        raise CropdusterError(failed)
    ws = json.loads((out / "world" / "summary.json").read_text())
    versions = sorted({str(v.get("version")) for v in ws["vehicles"]})
    extra = {
        "autopilot": f"ArduCopter SITL {', '.join(versions)}",
        "world_gaps": ws["gaps"],
        "sitl": str(args.sitl),
    }
    return finish(svc, out / "world", t0, extra)
