"""`cropduster world MISSION --observe CONN ... --sensors-out udp:HOST:PORT --out DIR`: the
mission's truth world beside any MAVLink vehicles (SITL, the emulator, real drones), fed by
their telemetry and pump output as an observer (cropduster.observer.service).

SIGINT or SIGTERM ends it cleanly (exit 0) with the run directory written: summary.json,
sprays.csv, readings.jsonl, truth.npz, amount.json. Bad input — an unreachable --observe, a
vehicle whose pump output is not configured, a --speedup its clock contradicts — is one line
and exit 2 (a CropdusterError through cropduster.cli.main).
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import signal
from pathlib import Path
from typing import Any

from cropduster.cli.fly import positive

__all__ = ["configure", "run"]


def configure(p: argparse.ArgumentParser) -> None:
    """The options of `cropduster world`."""
    p.add_argument("mission", metavar="MISSION", help="mission file (TOML)")
    p.add_argument(
        "--observe",
        action="append",
        required=True,
        metavar="CONN",
        help="a vehicle's observer connection (tcp:HOST:PORT such as SITL's SERIAL1 "
        "5762, udpin:HOST:PORT, a serial device); once per drone, in the "
        "mission's drone order",
    )
    p.add_argument(
        "--sensors-out",
        required=True,
        metavar="udp:HOST:PORT",
        help="where the ground sensors' readings go (one JSON datagram each)",
    )
    p.add_argument(
        "--speedup",
        type=positive("--speedup"),
        default=1.0,
        metavar="S",
        help="vehicle seconds per wall second the vehicles run at (default 1)",
    )
    p.add_argument(
        "--out",
        type=Path,
        default=Path("world-run"),
        metavar="DIR",
        help="run directory (default ./world-run)",
    )
    p.add_argument(
        "--duration",
        type=positive("--duration"),
        default=None,
        metavar="S",
        help="stop at this world time (vehicle seconds; default: until a signal)",
    )
    p.add_argument(
        "--gap-s",
        type=positive("--gap-s"),
        default=3.0,
        metavar="S",
        help="vehicle seconds of silence that make a gap (default 3)",
    )
    p.add_argument(
        "--rate-hz",
        type=positive("--rate-hz"),
        default=10.0,
        metavar="HZ",
        help="GLOBAL_POSITION_INT and SERVO_OUTPUT_RAW rate asked for (default 10)",
    )
    p.add_argument(
        "--connect-timeout",
        type=positive("--connect-timeout"),
        default=30.0,
        metavar="S",
        help="wall seconds to wait for each vehicle (default 30)",
    )
    p.add_argument(
        "--set",
        dest="overrides",
        action="append",
        default=[],
        metavar="KEY.PATH=VALUE",
        help="override a mission value (repeatable)",
    )


def run(args: argparse.Namespace) -> int:
    """Host the world until a signal or --duration; print one line of truth at the end."""
    from cropduster.config import load_mission
    from cropduster.observer.service import WorldConfig, WorldService, parse_sensors_out

    mission = load_mission(args.mission, overrides=args.overrides)
    cfg = WorldConfig(
        mission=mission,
        observe=tuple(args.observe),
        sensors_out=parse_sensors_out(args.sensors_out),
        out=args.out,
        speedup=args.speedup,
        duration_s=args.duration,
        gap_s=args.gap_s,
        rate_hz=args.rate_hz,
        connect_timeout_s=args.connect_timeout,
    )
    svc = WorldService(cfg)

    async def main() -> dict[str, Any]:
        loop = asyncio.get_running_loop()
        for sig in (signal.SIGINT, signal.SIGTERM):
            with contextlib.suppress(NotImplementedError, RuntimeError):
                loop.add_signal_handler(sig, svc.stop)
        return await svc.run(on_ready=ready)

    def ready(w: WorldService) -> None:
        seen = ", ".join(f"sysid {v.link.sysid} ({v.link.conn})" for v in w.vehicles)
        print(f"cropduster world: observing {seen}; readings to {args.sensors_out}", flush=True)

    s = asyncio.run(main())
    gaps = len(s.get("gaps", []))
    print(
        f"cropduster world: {mission.name}, {len(cfg.observe)} vehicles, "
        f"{s.get('t_end_s', 0.0):.0f} s of world time, final/peak "
        f"{s.get('final_over_peak', 0.0):.3f} (uncontrolled "
        f"{s.get('uncontrolled_final_over_peak', 0.0):.3f}), {gaps} telemetry gap(s) -> "
        f"{cfg.out}",
        flush=True,
    )
    return 0
