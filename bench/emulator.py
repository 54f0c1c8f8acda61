"""How many emulated drones one emulator process holds at >= 10x real time.

Each drone gets the load a planner puts on it: LOCAL_POSITION_NED and GLOBAL_POSITION_INT at
10 Hz (simulated) requested with SET_MESSAGE_INTERVAL, and a SET_POSITION_TARGET_LOCAL_NED at
20 Hz (simulated). The emulator runs as its own process (``python -m cropduster_sim``) exactly
as deployed; the load generator is a light asyncio client (pre-encoded setpoints, header-only frame counting)
so that it is not the bottleneck on this 2-core machine. By default every drone flies (GUIDED,
armed, airborne, chasing a setpoint 40 m away); ``--idle`` leaves them on the ground.

A run "holds" when every drone receives both streams at >= 90 % of 10 Hz of simulated time, with
no telemetry gap over 0.5 simulated s, the client kept its setpoint rate, and afterwards every
drone ACKs a command within 1 s.
Prints a table, then the largest N held and the emulator's CPU per drone.

    python bench/emulator.py [--speedup 10] [--counts 8,16,32,48,64] [--seconds 5]
    python bench/emulator.py --counts 32 --profile emu.prof   # the emulator under cProfile
"""

from __future__ import annotations

import argparse
import asyncio
import math
import os
import struct
import subprocess
import sys
import time

from cropduster.link.codec import mavlink as M
from cropduster.link.codec import new_mavlink

TELEMETRY_HZ = 10.0
SETPOINT_HZ = 20.0
IDS = (M.MAVLINK_MSG_ID_LOCAL_POSITION_NED, M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT)


def cpu_seconds(pid: int) -> float:
    """utime + stime of a process (Linux /proc), seconds."""
    with open(f"/proc/{pid}/stat") as fh:
        fields = fh.read().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


class Drone(asyncio.Protocol):
    """One client: counts telemetry frames by id (header only) and their time_boot_ms."""

    def __init__(self, sysid: int) -> None:
        self.sysid = sysid
        self.buf = bytearray()
        self.counts = {i: 0 for i in IDS}
        self.stamps: list[int] = []
        self.transport = None
        self.acks = 0
        self.last_local = bytes(28)

    def altitude(self) -> float:
        """-z of the last LOCAL_POSITION_NED (time_boot_ms, x, y, z, ...)."""
        return -struct.unpack_from("<f", self.last_local, 12)[0]

    def connection_made(self, transport) -> None:
        self.transport = transport

    def data_received(self, data: bytes) -> None:
        buf = self.buf
        buf += data
        i, n = 0, len(buf)
        while i + 12 <= n:
            if buf[i] != 0xFD:
                i += 1
                continue
            length = buf[i + 1] + 12 + (13 if buf[i + 2] & 1 else 0)
            if i + length > n:
                break
            msgid = buf[i + 7] | (buf[i + 8] << 8) | (buf[i + 9] << 16)
            if msgid in self.counts:
                self.counts[msgid] += 1
                if msgid == IDS[0]:  # time_boot_ms leads; MAVLink 2 strips trailing zeros
                    self.last_local = bytes(buf[i + 10 : i + 10 + buf[i + 1]]).ljust(28, b"\0")
                    self.stamps.append(struct.unpack_from("<I", self.last_local)[0])
            elif msgid == M.MAVLINK_MSG_ID_COMMAND_ACK:
                self.acks += 1
            i += length
        del buf[:i]


def encode(msg, mav) -> bytes:
    return bytes(msg.pack(mav))


async def run_load(ports: list[int], speedup: float, seconds: float, fly: bool) -> dict:
    loop = asyncio.get_running_loop()
    drones: list[Drone] = []
    for i, port in enumerate(ports):
        _, d = await loop.create_connection(lambda i=i: Drone(i + 1), "127.0.0.1", port)
        drones.append(d)
    gcs = new_mavlink(255, 190)
    setpoints = []
    for d in drones:
        for mid in IDS:
            d.transport.write(
                encode(
                    M.MAVLink_command_long_message(
                        d.sysid, 0, M.MAV_CMD_SET_MESSAGE_INTERVAL, 0, mid, 1e6 / TELEMETRY_HZ, 0, 0, 0, 0, 0
                    ),
                    gcs,
                )
            )
        setpoints.append(
            encode(
                M.MAVLink_set_position_target_local_ned_message(
                    0, d.sysid, 0, M.MAV_FRAME_LOCAL_NED, 3576, 10.0, 5.0, -10.0, 0, 0, 0, 0, 0, 0, 0, 0
                ),
                gcs,
            )
        )
    hb = encode(M.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3), gcs)
    if fly:  # every drone flies: GUIDED, armed, took off to 10 m, chasing its setpoints
        await asyncio.sleep(6.0 / speedup)  # the boot period (--boot-s 5 below, simulated)
        for d in drones:
            for cmd, p in (
                (M.MAV_CMD_DO_SET_MODE, (1, 4)),
                (M.MAV_CMD_COMPONENT_ARM_DISARM, (1, 0)),
                (M.MAV_CMD_NAV_TAKEOFF, (0, 0, 0, 0, 0, 0, 10)),
            ):
                p = tuple(p) + (0,) * (7 - len(p))
                d.transport.write(encode(M.MAVLink_command_long_message(d.sysid, 0, cmd, 0, *p), gcs))
        await asyncio.sleep(9.0 / speedup)  # 3 s of spool-up, then the climb
        setpoints = []
        for k, d in enumerate(drones):  # a fixed target 40 m away in a different direction each
            ang = 2 * math.pi * k / len(drones)
            setpoints.append(
                encode(
                    M.MAVLink_set_position_target_local_ned_message(
                        0,
                        d.sysid,
                        0,
                        M.MAV_FRAME_LOCAL_NED,
                        3576,
                        40 * math.cos(ang),
                        40 * math.sin(ang),
                        -10.0,
                        0,
                        0,
                        0,
                        0,
                        0,
                        0,
                        0,
                        0,
                    ),
                    gcs,
                )
            )
    await asyncio.sleep(0.5)
    for d in drones:  # measure from here
        d.counts = {i: 0 for i in IDS}
        d.stamps.clear()
    period = 1.0 / (SETPOINT_HZ * speedup)
    sent = 0
    t0 = time.monotonic()
    next_t, next_hb = t0, t0
    while (now := time.monotonic()) - t0 < seconds:
        if now >= next_t:
            for d, sp in zip(drones, setpoints, strict=True):
                d.transport.write(sp)
            sent += 1
            next_t += period
            if next_t < now - 5 * period:  # the client itself fell behind: note it
                next_t = now
        if now >= next_hb:
            for d in drones:
                d.transport.write(hb)
            next_hb += 1.0 / speedup
        await asyncio.sleep(max(0.0, min(next_t, next_hb) - time.monotonic()))
    wall = time.monotonic() - t0
    # still responsive under the load: every drone ACKs a command within 1 s wall
    for d in drones:
        d.acks = 0
        d.transport.write(
            encode(
                M.MAVLink_command_long_message(
                    d.sysid,
                    0,
                    M.MAV_CMD_REQUEST_MESSAGE,
                    0,
                    M.MAVLINK_MSG_ID_AUTOPILOT_VERSION,
                    0,
                    0,
                    0,
                    0,
                    0,
                    0,
                ),
                gcs,
            )
        )
    t_ack = time.monotonic()
    while any(d.acks == 0 for d in drones) and time.monotonic() - t_ack < 1.0:
        await asyncio.sleep(0.005)
    acked = sum(1 for d in drones if d.acks)
    airborne = sum(1 for d in drones if d.altitude() > 5.0)
    for d in drones:
        d.transport.close()
    sim = wall * speedup
    rates = [min(d.counts.values()) / sim for d in drones]
    gaps = []
    for d in drones:
        s = d.stamps
        gaps.append(max((b - a for a, b in zip(s, s[1:], strict=False)), default=1e9) / 1000)
    return {
        "rate_min": min(rates),
        "rate_mean": sum(rates) / len(rates),
        "gap_max": max(gaps),
        "setpoint_rate": sent / sim,
        "wall": wall,
        "acked": acked,
        "n": len(drones),
        "airborne": airborne,
    }


def measure(n: int, speedup: float, seconds: float, fly: bool = True, profile: str | None = None) -> dict:
    prof = ["-m", "cProfile", "-o", profile] if profile else []  # written when it exits
    proc = subprocess.Popen(
        [
            sys.executable,
            *prof,
            "-m",
            "cropduster_sim",
            "--vehicles",
            str(n),
            "--speedup",
            str(speedup),
            "--base-port",
            "0",
            "--boot-s",
            "5",
        ],
        stdout=subprocess.PIPE,
        text=True,
    )
    try:
        ports = [int(proc.stdout.readline().rsplit(":", 1)[1]) for _ in range(n)]
        c0, w0 = cpu_seconds(proc.pid), time.monotonic()
        res = asyncio.run(run_load(ports, speedup, seconds, fly))
        c1, w1 = cpu_seconds(proc.pid), time.monotonic()
    finally:
        proc.terminate()
        proc.wait(10)
    res["cpu"] = (c1 - c0) / (w1 - w0)
    res["held"] = (
        res["rate_min"] >= 0.9 * TELEMETRY_HZ
        and res["gap_max"] <= 0.5
        and res["setpoint_rate"] >= 0.9 * SETPOINT_HZ
        and res["acked"] == n
        and (not fly or res["airborne"] == n)
    )
    return res


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--speedup", type=float, default=10.0)
    ap.add_argument("--counts", default="4,8,16,24,32,48,64")
    ap.add_argument("--seconds", type=float, default=5.0)
    ap.add_argument("--idle", action="store_true", help="drones stay on the ground (no flight)")
    ap.add_argument(
        "--profile",
        metavar="FILE",
        help="run the emulator under cProfile, stats to "
        "FILE (one count only; the profiler slows it, so 'held' does not apply)",
    )
    a = ap.parse_args(argv)
    counts = [int(c) for c in a.counts.split(",")]
    if a.profile and len(counts) != 1:
        ap.error(f"--profile {a.profile}: give one drone count (--counts N)")
    state = "idle" if a.idle else "flying"
    print(
        f"speedup {a.speedup:g}x; {state}; per drone: 2 streams x {TELEMETRY_HZ:g} Hz, setpoints "
        f"{SETPOINT_HZ:g} Hz (simulated); {os.cpu_count()} cores"
    )
    print(
        f"{'N':>4} {'held':>5} {'telem Hz min':>12} {'mean':>6} {'max gap s':>9} "
        f"{'setpt Hz':>8} {'acked':>6} {'flying':>6} {'emu CPU':>8} {'CPU/drone':>9}"
    )
    best, best_res = 0, None
    for n in counts:
        r = measure(n, a.speedup, a.seconds, fly=not a.idle, profile=a.profile)
        print(
            f"{n:>4} {'yes' if r['held'] else 'NO':>5} {r['rate_min']:>12.2f} "
            f"{r['rate_mean']:>6.2f} {r['gap_max']:>9.2f} {r['setpoint_rate']:>8.2f} "
            f"{r['acked']:>6} {r['airborne']:>6} "
            f"{100 * r['cpu']:>7.1f}% {100 * r['cpu'] / n:>8.2f}%",
            flush=True,
        )
        if r["held"]:
            best, best_res = n, r
        else:
            break
    if best_res is None:
        print("no drone count held the load")
        return 1
    print(
        f"largest N held at {a.speedup:g}x: {best} drones; emulator CPU per drone "
        f"{100 * best_res['cpu'] / best:.2f}% of a core "
        f"({1000 * best_res['cpu'] / best / a.speedup:.2f} ms CPU per simulated second)"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
