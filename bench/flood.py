"""A UDP flood against the planner's sensor port during a real 4-drone flight: the
command lag and the genuine readings kept at 0, 10k and 50k datagrams/s. Prints a table; no
assertions.

Each case flies the demo field's 4 drones in the emulator (its own process, sensors over UDP to
the planner) with `cropduster fly` (its own process), both on 127.0.0.1, while a third process
sends well-formed readings under invented ids (the cheapest datagrams to make, and the costliest
to refuse by reason) at the given rate from its own socket, all flight long. From the planner's
summary.json: the command lag behind the mission clock (median, p99, max; healthy below
vehicles.link_timeout_s), the readings accepted (every one a genuine sensor's: the flood carries
no registered id) and the share of the genuine samples they are (the rest never arrived: the
gaps in the registered sensors' sequences, summary.json's readings_missed), the flood refused
by its source's share before parsing (`rate`) and by the registry (`unregistered`), and the
datagrams the kernel dropped on the full socket buffer (SO_RXQ_OVFL).

Usage: python bench/flood.py [--rates 0,10000,50000] [--speedup 10] [--duration 120]
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from bench.planner import e2e_mission  # noqa: E402
from cropduster.cli.demo import start_emulator, start_world_clock, stop_emulator  # noqa: E402

FLOODER = r"""
import socket, sys, time
port, rate = int(sys.argv[1]), float(sys.argv[2])
s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
k, t0 = 0, time.monotonic()
while True:
    due = int((time.monotonic() - t0) * rate)
    while k < due:
        d = b'{"sensor":%d,"t":%d.5,"x_m":150.0,"y_m":40.0,"value":2000.0}' % (10**6 + k, k)
        try:
            s.sendto(d, ("127.0.0.1", port))
        except OSError:
            pass
        k += 1
    time.sleep(0.002)
"""


def flight(rate: float, speedup: float, duration: float) -> dict:
    """One 4-drone flight under a flood of `rate` datagrams/s: the planner's summary."""
    import socket

    with tempfile.TemporaryDirectory() as d:
        tmp = Path(d)
        mp = e2e_mission(tmp, 4, duration)
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            s.bind(("127.0.0.1", 0))
            port = s.getsockname()[1]
        proc, conns = start_emulator(mp, speedup, port, tmp / "emu")
        start_world_clock(proc, time.monotonic())  # its world runs from now, as the flight's
        flooder = None
        try:
            if rate > 0:
                flooder = subprocess.Popen([sys.executable, "-c", FLOODER, str(port), str(rate)])
            cmd = [sys.executable, "-m", "cropduster", "fly", str(mp), "--sensors", f"udp:127.0.0.1:{port}"]
            cmd += ["--out", str(tmp / "run"), "--speedup", str(speedup)]
            for c in conns:
                cmd += ["--vehicle", c]
            t0 = time.monotonic()
            r = subprocess.run(cmd, capture_output=True, text=True, timeout=900)
            wall = time.monotonic() - t0
        finally:
            if flooder is not None:
                flooder.terminate()
                flooder.wait(10)
            stop_emulator(proc)
        if r.returncode != 0:
            return {"error": (r.stderr.strip().splitlines() or ["?"])[-1]}
        s = json.loads((tmp / "run" / "summary.json").read_text())
        s["wall_s"] = wall
        return s


def main() -> None:
    """Fly each rate once and print the table."""
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--rates", default="0,10000,50000", help="flood rates, datagrams per wall second")
    p.add_argument("--speedup", type=float, default=10.0)
    p.add_argument("--duration", type=float, default=120.0, help="mission seconds flown per case")
    a = p.parse_args()
    rates = [float(x) for x in a.rates.split(",")]
    print(f"UDP flood during a 4-drone flight: demo field, {a.duration:g} s at speedup {a.speedup:g}")
    print(
        "flood/s    lag p50   lag p99   lag max   genuine kept        refused: rate  unregistered"
        "  kernel drops"
    )
    for rate in rates:
        s = flight(rate, a.speedup, a.duration)
        if "error" in s:
            print(f"{rate:>7.0f}    error: {s['error']}")
            continue
        got = s["readings"]
        accepted, missed = got.get("accepted", 0), s.get("readings_missed", 0)
        kept = 100.0 * accepted / max(accepted + missed, 1)
        lag = s["lag_s"]
        print(
            f"{rate:>7.0f}   {lag['median']:6.2f} s  {lag['p99']:6.2f} s  {lag['max']:6.2f} s  "
            f"{accepted:>7d} {kept:5.1f} %  {got.get('rate', 0):>13d}  {got.get('unregistered', 0):>12d}"
            f"  {s.get('readings_kernel_drops', 0):>12d}"
        )
    print(
        "target: lag p99 below vehicles.link_timeout_s = 1 s; genuine kept: accepted / (accepted +"
        " the registered sensors' samples that never arrived, from the gaps in their sequences)"
    )


if __name__ == "__main__":
    main()
