"""`cropduster sensor-send`: the reference sender of signed readings (docs/sensors.md), for
sensor makers to test against and for crews to feed a planner by hand.

Readings come from the command line (one) or from stdin (one JSON reading per line, the
unsigned wire format); each goes out as one signed UDP datagram. The counter starts at the
wall clock in microseconds, so a restarted sender stays above the counters it used before.
"""

from __future__ import annotations

import argparse
import socket
import sys
import time
from pathlib import Path

from cropduster.sensors import Reading, ReadingError, WindReading, decode
from cropduster.sensors.auth import SensorKeys, parse_key, read_keys, sign

EXIT_OK, EXIT_USAGE = 0, 2


def configure(p: argparse.ArgumentParser) -> None:
    p.add_argument("--to", required=True, metavar="udp:HOST:PORT", help="where the planner listens")
    key = p.add_mutually_exclusive_group(required=True)
    key.add_argument("--key", metavar="HEX", help="the sensor's key (or the shared key), hex")
    key.add_argument("--keys", type=Path, metavar="FILE", help="a keys file (ID,KEY_HEX lines)")
    p.add_argument("--sensor", help="sensor id (with --x-m, --y-m, --value: send one reading)")
    p.add_argument("--x-m", type=float, help="sensor position east, metres (field frame)")
    p.add_argument("--y-m", type=float, help="sensor position north, metres (field frame)")
    p.add_argument("--value", type=float, help="the measured density (model units)")
    p.add_argument("--t", type=float, default=None, help="sample time, s (default: now, Unix time)")
    p.add_argument(
        "--counter", type=int, default=None, help="first counter (default: the wall clock in microseconds)"
    )


def _address(text: str) -> tuple[str, int]:
    scheme, _, rest = text.partition(":")
    host, _, port = rest.rpartition(":")
    if scheme != "udp" or not host or not port.isdigit() or not 0 < int(port) < 65536:
        raise ReadingError("--to", text, "must be udp:HOST:PORT")
    return host, int(port)


def _readings(args: argparse.Namespace) -> list[Reading | WindReading]:
    one = (args.sensor, args.x_m, args.y_m, args.value)
    if any(v is not None for v in one):
        if any(v is None for v in one):
            raise ReadingError("--sensor", args.sensor, "needs --x-m, --y-m and --value with it")
        sensor: int | str = int(args.sensor) if args.sensor.isdigit() else args.sensor
        t = time.time() if args.t is None else args.t
        return [Reading(sensor, t, args.x_m, args.y_m, args.value)]
    return [decode(line) for line in sys.stdin if line.strip()]


def run(args: argparse.Namespace) -> int:
    try:
        host, port = _address(args.to)
        keys = (
            SensorKeys(shared=parse_key(args.key, "--key"))
            if args.key is not None
            else read_keys(str(args.keys), args.keys.read_text())
        )
        readings = _readings(args)
    except (ReadingError, OSError) as exc:
        print(f"cropduster sensor-send: error: {exc}", file=sys.stderr)
        return EXIT_USAGE
    counter = time.time_ns() // 1000 if args.counter is None else args.counter
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        for r in readings:
            key = keys.key_for(r.sensor)
            if key is None:
                print(f"cropduster sensor-send: error: no key for sensor {r.sensor!r}", file=sys.stderr)
                return EXIT_USAGE
            sock.sendto(sign(r, counter, key), (host, port))
            counter += 1
    print(f"sent {len(readings)} signed reading(s) to {host}:{port}, last counter {counter - 1}")
    return EXIT_OK
