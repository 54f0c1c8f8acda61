"""`cropduster fly`, `demo` and `replay`: the command lines of the planner service.

Bad options and an unreachable vehicle end in one line naming the problem and exit 2 (through
cropduster.cli.main: a CropdusterError), as does a --speedup the vehicles' own clocks contradict (the
flight is stopped); a signal stops a flight cleanly with exit 0, also while connecting; a pump-off
that the stop could not confirm makes it exit 1.
"""

from __future__ import annotations

import argparse
import asyncio
import math
from collections.abc import Callable
from pathlib import Path

from cropduster.choices import Autopilot, values
from cropduster.cli.args import out_dir
from cropduster.errors import ConfigError

__all__ = ["configure_fly", "run_fly", "signing_key", "positive", "readings_text"]


def positive(name: str) -> Callable[[str], float]:
    """An argparse type for option `name`: a finite number > 0, refused in one line otherwise."""

    def parse(text: str) -> float:
        try:
            v = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{name} = {text!r}: not a number") from None
        if not (math.isfinite(v) and v > 0):
            raise argparse.ArgumentTypeError(f"{name} = {text!r}: must be a positive number")
        return v

    return parse


def gcs_sysid(text: str) -> int:
    """--gcs-sysid: our heartbeat's MAVLink system id, an integer in 1..255."""
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"--gcs-sysid = {text!r}: not an integer") from None
    if not 1 <= v <= 255:
        raise argparse.ArgumentTypeError(f"--gcs-sysid = {text!r}: must be in 1..255")
    return v


def signing_key(hex_text: str | None, key_file: Path | None = None) -> bytes | None:
    """The 32-byte MAVLink 2 signing key from 64 hex digits (or a file holding them)."""
    if key_file is not None:
        try:
            hex_text = key_file.read_text().strip()
        except OSError as exc:
            raise ConfigError("--signing-key-file", str(key_file), exc.strerror or str(exc)) from None
    if hex_text is None:
        return None
    try:
        key = bytes.fromhex(hex_text)
    except ValueError:
        raise ConfigError("--signing-key", hex_text, "must be hex digits") from None
    if len(key) != 32:
        raise ConfigError("--signing-key", hex_text, f"must be 32 bytes (64 hex digits), got {len(key)}")
    return key


def readings_text(counts: dict[str, int]) -> str:
    """A validator's counts as `accepted N, rejected M (stale k, outside j)`."""
    counts = dict(counts)
    accepted = counts.pop("accepted", 0)
    why = ", ".join(f"{k} {n}" for k, n in sorted(counts.items(), key=lambda kv: -kv[1]))
    return f"accepted {accepted}, rejected {sum(counts.values())}" + (f" ({why})" if why else "")


def configure_fly(p: argparse.ArgumentParser) -> None:
    """The options of `cropduster fly`."""
    from cropduster.cli.live import add_web_arguments

    add_web_arguments(p)
    p.add_argument("mission", metavar="MISSION", help="mission file (TOML)")
    p.add_argument(
        "--vehicle",
        action="append",
        required=True,
        metavar="CONN",
        help="a drone's connection (tcp:, udpin:, udpout:, /dev/tty...,BAUD); repeat "
        "once per drone, in the order of the mission's vehicles.initial_m",
    )
    p.add_argument(
        "--sensors",
        metavar="SOURCE",
        help="sensor readings: udp:HOST:PORT (listen), tcp:HOST:PORT (one JSON "
        "reading per line) or file:PATH (a readings CSV played on the mission "
        "clock: a run's readings.csv or columns sensor,t,x_m,y_m,value)",
    )
    p.add_argument("--out", required=True, type=out_dir, metavar="DIR", help="run directory")
    p.add_argument(
        "--duration",
        type=positive("--duration"),
        metavar="S",
        help="mission seconds to fly (default run.t_end_s)",
    )
    p.add_argument(
        "--speedup",
        type=positive("--speedup"),
        default=1.0,
        metavar="S",
        help="vehicle seconds per wall second (the simulator's; 1 for hardware)",
    )
    p.add_argument("--signing-key", metavar="HEX", help="MAVLink 2 signing key (64 hex digits)")
    p.add_argument("--signing-key-file", type=Path, metavar="FILE")
    p.add_argument(
        "--autopilot",
        choices=values(Autopilot, exclude=(Autopilot.AUTO,)),  # AUTO is the default (None)
        default=None,
        help="force the backend (default: from each vehicle's HEARTBEAT)",
    )
    p.add_argument(
        "--gcs-out",
        metavar="CONN",
        help="forward every drone's telemetry, e.g. udpout:127.0.0.1:14550 (QGroundControl, MAVProxy)",
    )
    p.add_argument(
        "--gcs-sysid",
        type=gcs_sysid,
        default=255,
        metavar="N",
        help="our heartbeat's system id, 1..255: the vehicles' SYSID_MYGCS "
        "(MAV_GCS_SYSID on 4.7), so that their GCS failsafe watches us",
    )
    p.add_argument(
        "--no-guard",
        action="store_true",
        help="fly without preparing the on-board pump guard (one warning per vehicle; "
        "docs/reference.md#link-loss says what is lost)",
    )
    p.add_argument(
        "--set",
        dest="overrides",
        action="append",
        default=[],
        metavar="KEY.PATH=VALUE",
        help="override a mission value (repeatable)",
    )
    p.add_argument(
        "--relaunch",
        action="store_true",
        help="take off again a drone that landed out of the planner's control (its failsafe "
        "after a link loss) once its link is back; without it, it stays out of the coverage",
    )
    p.add_argument(
        "--refill-confirm",
        action="store_true",
        help="a drone landed at its refill station waits, pump off, until the crew confirms the "
        "refill: Enter on this terminal (every drone waiting) or its sysid and Enter",
    )
    p.add_argument(
        "--connect-timeout",
        type=positive("--connect-timeout"),
        default=30.0,
        metavar="S",
        help="vehicle seconds to wait for each HEARTBEAT",
    )


def run_fly(args: argparse.Namespace) -> int:
    """Fly the team (see the module doc); the exit code of exit_code()."""
    from cropduster.cli.live import web_address, web_starter
    from cropduster.cli.running import fly_with, load_feed, play_feed
    from cropduster.config import load_mission
    from cropduster.sensors.ingest import parse_sensors
    from cropduster.service.crew_confirm import CrewConfirm
    from cropduster.service.options import ServiceConfig

    def crew_confirm() -> CrewConfirm:
        """The crew's confirmations on stdin, its messages as this command's lines."""
        return CrewConfirm.stdin(lambda text: print(f"cropduster fly: {text}", flush=True))

    mission = load_mission(args.mission, overrides=args.overrides)
    sensors = parse_sensors(args.sensors) if args.sensors else None
    starters = []
    if sensors is not None and sensors.kind == "file" and sensors.path is not None:
        # a file is played on the mission clock beside the service, not listened to
        starters.append(play_feed(load_feed("--sensors", sensors.path)))
        sensors = None
    cfg = ServiceConfig(
        mission=mission,
        vehicles=tuple(args.vehicle),
        out=args.out,
        sensors=sensors,
        duration_s=args.duration,
        speedup=args.speedup,
        signing_key=signing_key(args.signing_key, args.signing_key_file),
        autopilot=args.autopilot or "auto",
        gcs_out=args.gcs_out,
        gcs_sysid=args.gcs_sysid,
        connect_timeout_s=args.connect_timeout,
        relaunch=bool(getattr(args, "relaunch", False)),
        refill_confirm=crew_confirm() if getattr(args, "refill_confirm", False) else False,
        guard=not args.no_guard,
    )
    cfg.check_spellings()  # a bad --vehicle / --gcs-out in one line, before "connecting"
    web = web_address(args.web)
    if web is not None:
        starters.append(
            web_starter(
                web,
                args.web_token,
                mission,
                lambda url: print(f"cropduster fly: live map at {url}", flush=True),
                tiles=args.web_tiles,
            )
        )
    svc = asyncio.run(
        fly_with(
            cfg,
            starters,
            connecting=lambda: print(
                f"cropduster fly: connecting to {len(cfg.vehicles)} vehicles "
                f"(--connect-timeout {cfg.connect_timeout_s:g} s)",
                flush=True,
            ),
            ready=lambda s: print(
                f"cropduster fly: {len(s.drones)} vehicles connected "
                f"({', '.join(f'sysid {d.link.state.system_id}' for d in s.drones)}), flying "
                f"{s.duration_s:g} s at speedup {cfg.speedup:g} -> {cfg.out}",
                flush=True,
            ),
        )
    )
    if svc.stop_reason == "signal during connect":
        print(f"cropduster fly: stopped while connecting (signal): nothing flew -> {cfg.out}", flush=True)
        return 0
    if svc.write_error:
        return disk_stop(svc.write_error)
    if cfg.figures:
        svc.write_figures()
    s = svc.summary()
    bound = float(mission.vehicles.link_timeout_s)
    print(
        f"cropduster fly: stopped ({s['stopped_by']}) at t = {s['t_end_s']:.1f} s after "
        f"{s['ticks']} ticks, readings {readings_text(s['readings'])}, command lag p99 "
        f"{s['lag_s']['p99']:.2f} s (healthy: below vehicles.link_timeout_s = {bound:g} s) "
        f"-> {cfg.out}",
        flush=True,
    )
    if s["lag_s"]["p99"] > bound:
        print(
            f"cropduster fly: WARNING: command lag p99 {s['lag_s']['p99']:.2f} s exceeds "
            f"vehicles.link_timeout_s = {bound:g} s: the planner fell behind its drones",
            flush=True,
        )
    from cropduster.refills import refills_text

    if line := refills_text(s):  # per drone: refills and seconds queued
        print(f"cropduster fly: {line}", flush=True)
    from cropduster.record.at_end import record_at_end  # the application record, from the tlogs

    print(f"cropduster fly: {record_at_end(cfg.out, mission)[1]}", flush=True)
    grounded = svc.never_flew()
    if grounded and s["stopped_by"] == "duration":  # a signal may stop it before any took off
        import sys

        print(f"cropduster fly: error: no drone flew: {'; '.join(grounded)}", file=sys.stderr, flush=True)
        return max(exit_code(s), 1)
    return exit_code(s)


def disk_stop(why: str) -> int:
    """Exit 1 with one line: the run directory could not be written mid-flight, so the flight
    was stopped (pumps off, then RTL/LAND) without its record."""
    import sys

    print(
        f"cropduster fly: error: cannot write the run directory ({why}): stopped, pumps off, team sent home",
        file=sys.stderr,
        flush=True,
    )
    return 1


def exit_code(summary: dict) -> int:
    """0 for a clean stop; 2 (one line on stderr) when the vehicles run at another speed than
    --speedup (the flight was stopped); 1 when a vehicle's pump-off at the stop was not
    confirmed: its pump may still run."""
    import sys

    if summary.get("speedup_mismatch"):
        print(f"cropduster: error: {summary['speedup_mismatch']}", file=sys.stderr, flush=True)
        return 2
    refused = summary.get("pump_off_refused_at_stop") or []
    if refused:
        print(
            f"cropduster fly: error: the pump-off at the stop was not confirmed by vehicle(s) "
            f"{', '.join(str(i + 1) for i in refused)} (see summary.json): check the pumps",
            file=sys.stderr,
            flush=True,
        )
        return 1
    return 0
