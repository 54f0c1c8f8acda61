"""`cropduster prepare MISSION --vehicle CONN [--vehicle ...]`: the on-board pump guard put in
place on each vehicle for the mission (cropduster.service.guard: script uploaded by MAVLink FTP
unless the vehicle holds the same file, SCR_ENABLE, a reboot on the ground when needed, the CDG_*
parameters) and checked running by its announced hash; one line per vehicle. `fly` does the same
before arming, and redoes nothing for a vehicle prepared for the same mission and speedup. A
vehicle whose guard does not run is named in one line, exit 2."""

from __future__ import annotations

import argparse
import asyncio
from pathlib import Path
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from cropduster.config import Mission

__all__ = ["configure", "run"]


def configure(p: argparse.ArgumentParser) -> None:
    """The options (the connection ones as `fly` spells them)."""
    from cropduster.cli.fly import gcs_sysid, positive

    p.add_argument("mission", metavar="MISSION", help="mission file (TOML)")
    p.add_argument(
        "--vehicle",
        action="append",
        required=True,
        metavar="CONN",
        help="a vehicle (repeatable), e.g. tcp:127.0.0.1:5760",
    )
    p.add_argument(
        "--speedup", type=positive("--speedup"), default=1.0, metavar="S", help="as fly's --speedup"
    )
    p.add_argument("--gcs-sysid", type=gcs_sysid, default=255, metavar="N", help="as fly's --gcs-sysid")
    p.add_argument("--signing-key", metavar="HEX", help="MAVLink 2 signing key (64 hex digits)")
    p.add_argument("--signing-key-file", type=Path, metavar="FILE")
    p.add_argument(
        "--connect-timeout",
        type=positive("--connect-timeout"),
        default=30.0,
        metavar="S",
        help="vehicle seconds to wait for each HEARTBEAT",
    )


async def _prepare(args: argparse.Namespace, mission: Mission) -> list[str]:
    """Connect, prepare every vehicle together, close; the report lines."""
    from cropduster.cli.fly import signing_key
    from cropduster.errors import LinkError
    from cropduster.link.ardupilot import ArduPilotLink
    from cropduster.link.vehicle import LinkConfig
    from cropduster.service.guard import prepare_link

    key = signing_key(args.signing_key, args.signing_key_file)
    links = []
    try:
        for conn in args.vehicle:
            cfg = LinkConfig(
                connection=conn,
                origin=mission.field.origin,
                system_id=args.gcs_sysid,
                signing_key=key,
                speedup=args.speedup,
                heartbeat_s=0.5,
                pump_servo=int(mission.vehicles.pump_servo),
                connect_timeout_s=args.connect_timeout,
            )
            link = ArduPilotLink(cfg)
            links.append(link)
            await link.connect()
        jobs = [prepare_link(link, mission, f"vehicle {i + 1}", args.speedup) for i, link in enumerate(links)]
        results = await asyncio.gather(*jobs, return_exceptions=True)
        lines = []
        for i, r in enumerate(results):
            if isinstance(r, BaseException):
                raise LinkError(str(r).splitlines()[0] if str(r) else type(r).__name__)
            _, gcfg, done = r
            yes = {True: "yes", False: "no"}
            lines.append(
                f"cropduster prepare: vehicle {i + 1} {args.vehicle[i]}: pump guard running, cfg "
                f"{gcfg.hash:08X} (uploaded {yes[done.uploaded]}, rebooted {yes[done.rebooted]}, "
                f"configured {yes[done.configured]})"
            )
        return lines
    finally:
        for link in links:
            await link.close()


def run(args: argparse.Namespace) -> int:
    """Prepare every vehicle; exit 0 once each guard runs the mission's configuration."""
    from cropduster.config import load_mission
    from cropduster.errors import ConfigError
    from cropduster.link.transport import resolve_connection

    mission = load_mission(args.mission)
    for conn in args.vehicle:
        try:
            resolve_connection(conn)
        except ValueError as exc:
            raise ConfigError("--vehicle", conn, str(exc).split(": ", 1)[-1]) from None
    for line in asyncio.run(_prepare(args, mission)):
        print(line, flush=True)
    return 0
