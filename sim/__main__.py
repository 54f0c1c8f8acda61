"""cropduster-sim (or python -m cropduster_sim): N emulated MAVLink 2 copters on TCP, optionally
a world.

Vehicles are numbered by system id, 1..N, as ``cropduster fly`` numbers them: vehicle n has
system id n, component 1, and serves on TCP HOST:(base-port + 10 (n - 1)). One line per vehicle
is printed when ready; SIGINT/SIGTERM stop it cleanly (exit 0, logs flushed). Bad arguments print
one line naming the option and value, exit 2.
"""

from __future__ import annotations

import argparse
import asyncio
import signal
import sys
from pathlib import Path

from cropduster.geo import GeoOrigin
from cropduster.link.codec import signing_key_from_hex
from cropduster_sim.emulator import DEFAULT_HOME, Emulator, EmulatorConfig
from cropduster_sim.params import read_parm


def _home(text: str) -> GeoOrigin:
    parts = text.split(",")
    if len(parts) not in (2, 3):
        raise ValueError(f"--home = {text!r}: expected LAT,LON[,ALT]")
    try:
        vals = [float(p) for p in parts]
    except ValueError:
        raise ValueError(f"--home = {text!r}: not numbers") from None
    try:
        return GeoOrigin(*vals)
    except ValueError as exc:
        raise ValueError(f"--home = {text!r}: {exc}") from None


DESCRIPTION = "N emulated MAVLink 2 copters on TCP (ArduCopter 4.7 or PX4), optionally a world."
EPILOG = (
    "Vehicles are numbered by system id, 1..N: vehicle n has system id n and serves on TCP "
    "port base-port + 10 (n - 1) (also base-port + 10 (n - 1) + 2, as SITL's second port; "
    "--base-port 0 picks free ports). A line 'vehicle n sysid n tcp:HOST:PORT' is printed "
    "for each when it is ready. SIGINT or SIGTERM stops it (exit 0, logs flushed); a bad "
    "option prints one line and exits 2."
)


def build_parser() -> argparse.ArgumentParser:
    """The command line (plain-text help: the module docstring is for readers of the code)."""
    p = argparse.ArgumentParser(prog="cropduster-sim", description=DESCRIPTION, epilog=EPILOG)
    p.add_argument(
        "--vehicles", type=int, default=None, help="number of vehicles (default 1, or the mission's count)"
    )
    p.add_argument("--mission", type=Path, help="mission TOML: hosts the simulated world")
    p.add_argument("--home", type=str, help="LAT,LON[,ALT] of vehicle 1 (without a mission origin)")
    p.add_argument("--speedup", type=float, default=1.0, help="simulated seconds per wall second")
    p.add_argument(
        "--base-port", type=int, default=5760, help="TCP port of vehicle 1 (default 5760; 0: free ports)"
    )
    p.add_argument("--host", default="127.0.0.1", help="address to serve on (default 127.0.0.1)")
    p.add_argument(
        "--allow-remote",
        action="store_true",
        help="allow a non-loopback --host or --sensors-out (off: loopback only)",
    )
    p.add_argument("--signing-key", type=str, help="64 hex digits: MAVLink 2 signing key")
    p.add_argument("--sensors-out", type=str, help="udp:HOST:PORT for sensor readings (JSON)")
    p.add_argument("--log", type=Path, help="directory for tracks, events, sprays, truth")
    p.add_argument("--drop", type=float, default=0.0, help="probability of dropping a frame")
    p.add_argument("--latency-ms", type=float, default=0.0, help="added one-way latency, simulated ms")
    p.add_argument(
        "--autopilot",
        choices=("ardupilot", "px4"),
        default="ardupilot",
        help="the autopilot the vehicles behave as (default ardupilot)",
    )
    p.add_argument(
        "--boot-s",
        type=float,
        default=41.0,
        help="simulated seconds from the first client to a usable EKF (SITL: ~41)",
    )
    p.add_argument(
        "--params",
        type=Path,
        help="ArduPilot .parm file applied at boot (as SITL's --defaults), e.g. sim/params/spray-drone.parm",
    )
    p.add_argument("--seed", type=int, default=0, help="seed of --drop's random draws (default 0)")
    p.add_argument(
        "--workdir",
        type=Path,
        help="vehicle n's folder is WORKDIR/vehicle-n (its scripts/, FTP root; default: temporary)",
    )
    p.add_argument(
        "--no-scripting", action="store_true", help="firmware without Lua scripting (ArduPilot vehicles)"
    )
    p.add_argument(
        "--world-start",
        choices=("boot", "stdin"),
        default="boot",
        help="when the world's clock starts: with the emulator (boot, the default), or held at 0 "
        "until a line 'start MONOTONIC_S' on stdin names the mission's time 0 as a "
        "time.monotonic() stamp (stdin; cropduster demo sends it)",
    )
    return p


def config_from_args(a: argparse.Namespace):
    """Validated (EmulatorConfig, world factory or None)."""
    home = _home(a.home) if a.home else DEFAULT_HOME
    key = signing_key_from_hex(a.signing_key) if a.signing_key else None
    n = 1 if a.vehicles is None else a.vehicles
    cfg = EmulatorConfig(
        vehicles=n,
        home=home,
        speedup=a.speedup,
        host=a.host,
        base_port=a.base_port,
        signing_key=key,
        drop=a.drop,
        latency_ms=a.latency_ms,
        autopilot=a.autopilot,
        boot_s=a.boot_s,
        log_dir=a.log,
        seed=a.seed,
        allow_remote=a.allow_remote,
        scripting=not a.no_scripting,
        workdir=a.workdir,
        params=tuple(read_parm(a.params)) if a.params else (),
    )
    if cfg.params and cfg.autopilot == "ardupilot":
        from cropduster_sim.params import ardupilot_specs

        known = ardupilot_specs(1)
        for name, _value in cfg.params:
            if name not in known:
                raise ValueError(f"--params = {str(a.params)!r}: {name}: no such ArduCopter parameter")
    factory = None
    if a.sensors_out and not a.mission:
        raise ValueError(f"--sensors-out = {a.sensors_out!r}: needs --mission (the world)")
    if a.world_start != "boot" and not a.mission:
        raise ValueError(f"--world-start = {a.world_start!r}: needs --mission (the world)")
    if a.mission:
        from cropduster.config import load_mission
        from cropduster_sim.world import emulator_config_for, parse_udp_target, world_factory

        mission = load_mission(a.mission)
        if a.vehicles is not None and a.vehicles != mission.vehicles.count:
            raise ValueError(f"--vehicles = {a.vehicles}: the mission has {mission.vehicles.count} vehicles")
        cfg = emulator_config_for(mission, cfg)
        if a.home and mission.field.origin is not None:
            raise ValueError(
                f"--home = {a.home!r}: the mission has a field origin, which "
                "places the vehicles (drop --home)"
            )
        out = parse_udp_target(a.sensors_out, a.allow_remote) if a.sensors_out else None
        factory = world_factory(mission, sensors_out=out, log_dir=a.log, held=a.world_start == "stdin")
    return cfg, factory


async def stdin_reader() -> asyncio.StreamReader:
    """stdin as a stream (a pipe, a socket or a character device; a ValueError otherwise)."""
    reader = asyncio.StreamReader()
    loop = asyncio.get_running_loop()
    await loop.connect_read_pipe(lambda: asyncio.StreamReaderProtocol(reader), sys.stdin)
    return reader


async def read_start(emu: Emulator, reader: asyncio.StreamReader) -> None:
    """Start the world at each start signal read (`--world-start stdin`; the first counts,
    sim/world.py); a malformed line is named on stderr and skipped; ends at EOF."""
    from cropduster_sim.world import parse_start_line

    while line := await reader.readline():
        try:
            emu.start_world(parse_start_line(line.decode(errors="replace")))
        except ValueError as exc:
            print(f"cropduster-sim: error: {exc}", file=sys.stderr)


async def run(cfg: EmulatorConfig, factory=None, ready=print, start_from_stdin: bool = False) -> int:
    """Serve until SIGINT/SIGTERM (exit 0) or until the tick task dies (exit 1); the log is
    flushed either way. Signal handlers go in before the ready lines, so a supervisor that
    signals as soon as it reads them still gets a clean stop. With ``start_from_stdin`` the
    world's clock starts at the start signal read from stdin."""
    stop = asyncio.Event()
    loop = asyncio.get_running_loop()
    for sig in (signal.SIGINT, signal.SIGTERM):
        try:
            loop.add_signal_handler(sig, stop.set)
        except (NotImplementedError, RuntimeError):  # not the main thread / platform
            pass
    reader = None
    if start_from_stdin:  # refused before anything serves
        try:
            reader = await stdin_reader()
        except ValueError as exc:  # stdin a regular file
            print(f"cropduster-sim: error: --world-start = 'stdin': {exc}", file=sys.stderr)
            return 2
    emu = Emulator(cfg, factory)
    await emu.start()
    for v, (host, port) in zip(emu.vehicles, emu.addresses, strict=True):
        ready(f"vehicle {v.sysid} sysid {v.sysid} tcp:{host}:{port}")
    sys.stdout.flush()
    waits = [asyncio.ensure_future(stop.wait()), asyncio.ensure_future(emu.failed.wait())]
    starter = None if reader is None else asyncio.ensure_future(read_start(emu, reader))
    try:
        await asyncio.wait(waits, return_when=asyncio.FIRST_COMPLETED)
    finally:
        for w in waits:
            w.cancel()
        if starter is not None:
            starter.cancel()
            await asyncio.gather(starter, return_exceptions=True)
        await emu.stop()
    if emu.failed.is_set():
        print(f"cropduster-sim: error: the tick task died: {emu.errors[-1:]}", file=sys.stderr)
        return 1
    return 0


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        cfg, factory = config_from_args(args)
    except (ValueError, OSError) as exc:
        print(f"cropduster-sim: error: {exc}", file=sys.stderr)
        return 2
    try:
        return asyncio.run(run(cfg, factory, start_from_stdin=args.world_start == "stdin"))
    except OSError as exc:  # e.g. the port is taken
        print(f"cropduster-sim: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
