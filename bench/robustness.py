"""How fast the MAVLink parser eats garbage, and how long a clean client waits while others attack.

1. Parser throughput (MB/s, one FrameParser fed in 4 KiB chunks, as the emulator feeds it) on
   random bytes, mutated frames (a telemetry mix, half its frames with one byte flipped, inserted
   or deleted; a line also says how many of the intact frames were decoded), and the worst
   patterns: runs of 0xFE, runs of 0xFD, and ``FD 00 00`` repeated.
   Target: >= 2 MB/s on every pattern.
2. Clean-client latency: the emulator runs as its own process (``python -m cropduster_sim``, as deployed);
   N hostile clients send garbage (the patterns above, cycled) as fast as their sockets take it,
   while one clean client times PARAM_REQUEST_READ -> PARAM_VALUE round trips.
   Target: <= 100 ms with 10 hostile clients.

    python bench/robustness.py [--mib 4] [--hostile 0,1,5,10] [--requests 40]
"""

from __future__ import annotations

import argparse
import os
import random
import socket
import statistics
import subprocess
import sys
import threading
import time

from cropduster.link.codec import FrameParser, mavlink, new_mavlink

CHUNK = 4096
TARGET_MBPS = 2.0
TARGET_LATENCY_S = 0.100


def telemetry_frames(rng: random.Random, n: int) -> list[bytes]:
    """n genuine frames of what a vehicle streams (heartbeat, positions, attitude, params)."""
    tx = new_mavlink(1, 1)
    makers = [
        lambda: mavlink.MAVLink_heartbeat_message(2, 3, 81, 4, 4, 3),
        lambda: mavlink.MAVLink_global_position_int_message(
            rng.randrange(2**31),
            rng.randrange(-(10**9), 10**9),
            rng.randrange(-(10**9), 10**9),
            584000,
            10000,
            100,
            -50,
            0,
            9000,
        ),
        lambda: mavlink.MAVLink_local_position_ned_message(
            rng.randrange(2**31), rng.random(), rng.random(), -10.0, 0.1, 0.2, 0.0
        ),
        lambda: mavlink.MAVLink_attitude_message(rng.randrange(2**31), 0.01, -0.02, 1.5, 0, 0, 0),
        lambda: mavlink.MAVLink_param_value_message(b"WPNAV_SPEED", 1000.0, 9, 1300, 7),
    ]
    return [bytes(rng.choice(makers)().pack(tx)) for _ in range(n)]


def mutate(rng: random.Random, frame: bytes) -> bytes:
    b = bytearray(frame)
    i = rng.randrange(len(b))
    op = rng.randrange(3)
    if op == 0:
        b[i] ^= 1 << rng.randrange(8)
    elif op == 1:
        b.insert(i, rng.randrange(256))
    else:
        del b[i]
    return bytes(b)


def mutated_stream(rng: random.Random, nbytes: int) -> tuple[bytes, int]:
    """About nbytes of telemetry, every other frame (at random) mutated; and the intact count."""
    out, intact = bytearray(), 0
    while len(out) < nbytes:
        for f in telemetry_frames(rng, 1000):
            if rng.random() < 0.5:
                out += mutate(rng, f)
            else:
                out += f
                intact += 1
    return bytes(out), intact


def patterns(nbytes: int, seed: int = 1) -> dict[str, bytes]:
    rng = random.Random(seed)
    return {
        "random bytes": rng.randbytes(nbytes),
        "mutated frames": mutated_stream(rng, nbytes)[0],
        "0xFE run": b"\xfe" * nbytes,
        "0xFD run": b"\xfd" * nbytes,
        "FD 00 00 repeated": b"\xfd\x00\x00" * (nbytes // 3),
    }


def throughput(data: bytes) -> tuple[float, int]:
    """MB/s (1e6 bytes) for one parser fed ``data`` in CHUNK pieces, and frames decoded."""
    p = FrameParser(new_mavlink(255, 190))
    t0 = time.perf_counter()
    got = 0
    for i in range(0, len(data), CHUNK):
        got += len(p.feed(data[i : i + CHUNK]))
    return len(data) / (time.perf_counter() - t0) / 1e6, got


class Hostile(threading.Thread):
    """Sends garbage to the emulator as fast as the socket takes it (and never reads)."""

    def __init__(self, port: int, payload: bytes) -> None:
        super().__init__(daemon=True)
        self.port, self.payload = port, payload
        self.sent = 0
        self.stop = threading.Event()

    def run(self) -> None:
        with socket.create_connection(("127.0.0.1", self.port)) as s:
            while not self.stop.is_set():
                s.sendall(self.payload)
                self.sent += len(self.payload)


def param_round_trips(port: int, n: int) -> list[float]:
    """Wall seconds from a PARAM_REQUEST_READ to its PARAM_VALUE, n times, on one clean client."""
    mav = new_mavlink(255, 190)
    parser = FrameParser(new_mavlink(255, 190))
    out = []
    with socket.create_connection(("127.0.0.1", port)) as s:
        s.settimeout(10)
        for _ in range(n):
            req = bytes(mavlink.MAVLink_param_request_read_message(1, 1, b"WPNAV_SPEED", -1).pack(mav))
            t0 = time.perf_counter()
            s.sendall(req)
            while not any(m.get_type() == "PARAM_VALUE" for m in parser.feed(s.recv(65536))):
                pass
            out.append(time.perf_counter() - t0)
            time.sleep(0.02)
    return out


def latency(counts: list[int], requests: int, nbytes: int) -> list[tuple[int, list[float], float]]:
    proc = subprocess.Popen(
        [sys.executable, "-m", "cropduster_sim", "--base-port", "0", "--boot-s", "0"],
        stdout=subprocess.PIPE,
        text=True,
    )
    payloads = list(patterns(1 << 16, seed=7).values())
    rows = []
    try:
        port = int(proc.stdout.readline().rsplit(":", 1)[1])
        param_round_trips(port, 3)  # warm up
        for n in counts:
            hs = [Hostile(port, payloads[i % len(payloads)]) for i in range(n)]
            for h in hs:
                h.start()
            time.sleep(0.5)
            t0 = time.perf_counter()
            rtt = param_round_trips(port, requests)
            rate = sum(h.sent for h in hs) / (time.perf_counter() - t0) / 1e6
            for h in hs:
                h.stop.set()
            for h in hs:
                h.join(5)
            rows.append((n, rtt, rate))
    finally:
        proc.terminate()
        proc.wait(10)
    return rows


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--mib", type=float, default=4.0, help="MiB of each pattern for the parser")
    ap.add_argument("--hostile", default="0,1,5,10", help="hostile client counts")
    ap.add_argument("--requests", type=int, default=40, help="round trips timed per count")
    a = ap.parse_args(argv)
    nbytes = int(a.mib * 2**20)
    ok = True
    print(f"parser throughput ({a.mib:g} MiB per pattern, fed in {CHUNK} B chunks; {os.cpu_count()} cores)")
    print(f"{'pattern':<20} {'MB/s':>8} {'frames':>8}  target >= {TARGET_MBPS:g} MB/s")
    for name, data in patterns(nbytes).items():
        mbps, frames = throughput(data)
        ok &= mbps >= TARGET_MBPS
        print(f"{name:<20} {mbps:>8.1f} {frames:>8}  {'ok' if mbps >= TARGET_MBPS else 'MISSED'}")
    data, intact = mutated_stream(random.Random(2), nbytes)
    frames = throughput(data)[1]
    print(
        f"mutated frames: {frames} decoded of {intact} intact (extra = mutations that kept a "
        "valid frame, e.g. a byte inserted before its marker)"
    )
    print()
    print("clean-client PARAM_REQUEST_READ -> PARAM_VALUE while N hostile clients send garbage")
    print(
        f"{'N':>3} {'median ms':>10} {'p95 ms':>8} {'max ms':>8} {'hostile MB/s':>13}  "
        f"target <= {1000 * TARGET_LATENCY_S:g} ms at N=10"
    )
    for n, rtt, rate in latency([int(c) for c in a.hostile.split(",")], a.requests, nbytes):
        rtt.sort()
        p95 = rtt[min(len(rtt) - 1, int(0.95 * len(rtt)))]
        met = p95 <= TARGET_LATENCY_S
        if n >= 10:
            ok &= met
        print(
            f"{n:>3} {1000 * statistics.median(rtt):>10.1f} {1000 * p95:>8.1f} "
            f"{1000 * rtt[-1]:>8.1f} {rate:>13.1f}  {'ok' if met else 'MISSED'}"
        )
    return 0 if ok else 1


if __name__ == "__main__":
    raise SystemExit(main())
