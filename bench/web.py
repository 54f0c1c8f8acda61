"""What the live map costs a real planner: `cropduster demo --web` with 16 drones, watched or not.

Each run is a whole `cropduster demo` (the emulator in its own process, the planner in another)
of the demo field with ``--drones`` spray drones along the south edge and ``run.t_end_s`` cut to
``--t-end``, serving the live map on a free port. Three kinds of run, interleaved over
``--rounds`` (a shared machine's load changes under a run), the order turned each round:

- ``no browser``: the map served, nobody watching;
- ``N browsers``: N protocol clients in one other process that read like the page does (GET the
  page, its script and style, then the WebSocket, every message read and ``json.loads``-ed); not
  headless Chromium: N of them would take the planner's 2 cores from it, and a real browser
  watches from another machine;
- ``N + 1 stalled``: the same, plus a client that completes the WebSocket handshake and then
  never reads again (its receive buffer 4 KiB).

Prints per run the run's own command lag (summary.json's ``lag_s``: how many mission seconds
each tick started after its time, as the demo's closing screen shows it; the per-tick lags go
to flight.json beside it, to show when the late ticks came), the planner's CPU seconds to the
end of its flight (a cost the machine's load hardly moves, unlike the lag), the machine's load
average at its start and end, the messages and bytes the browsers read, and every ``--every``
wall seconds the planner process's RSS and the map connections it holds (``ss``: the stalled
one's cut shows as a drop by one); then the medians over rounds: the p99 and CPU of the watched
runs against the unwatched ones, and the RSS at the end of each run. The planner must keep its
clock for the lag to mean anything: at speedup 5 and 10 on the shared 2-core machine (load 5-9)
16 drones fell behind by up to 58 s (the lag grows run-long, so its p99 is the backlog), hence
speedup 2 by default.

    python bench/web.py [--drones 16] [--clients 10] [--t-end 100] [--rounds 3] [--speedup 2]
                        [--out bench-web]
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
DEMO_MISSION = ROOT / "missions" / "demo-field.toml"
URL_MARK = "live map at "
# The demo run as `cropduster demo`, its per-tick lag (summary.json keeps only its median, p99
# and max: this shows when the late ticks came) and the planner's CPU seconds up to the end of
# its flight (all its threads; not the emulator's, not the figures') written to flight.json.
DEMO = r"""
import json, sys, time
from pathlib import Path
from cropduster.cli.main import main
from cropduster.service.recorder import Recorder

finish = Recorder.finish

def dump(self, summary):
    finish(self, summary)
    flight = {"lags": self.lags, "cpu_s": time.process_time()}  # the planner's CPU to the end of its flight
    Path(self.run.out, "flight.json").write_text(json.dumps(flight))

Recorder.finish = dump
sys.exit(main(sys.argv[1:]))
"""

CLIENTS = r'''
"""N browsers that read every message, and optionally one that stalls after its first frame."""
import asyncio, json, signal, socket, sys
import aiohttp

stats = {"messages": 0, "bytes": 0, "connected": 0}

async def reader(base):
    async with aiohttp.ClientSession() as s:
        for path in ("", "map.js", "map.css"):  # what a page loads before its WebSocket
            async with s.get(base + path) as r:
                await r.read()
        async with s.ws_connect(base + "ws", max_msg_size=0) as ws:
            stats["connected"] += 1
            async for m in ws:
                json.loads(m.data)
                stats["messages"] += 1
                stats["bytes"] += len(m.data)

async def stalled(host, port):
    sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
    sock.connect((host, port))
    sock.sendall(b"GET /ws HTTP/1.1\r\nHost: x\r\nUpgrade: websocket\r\nConnection: Upgrade\r\n"
                 b"Sec-WebSocket-Key: dGhlIHNhbXBsZSBub25jZQ==\r\nSec-WebSocket-Version: 13\r\n\r\n")
    assert b" 101 " in sock.recv(1024).split(b"\r\n")[0] + b" "
    stats["connected"] += 1
    await asyncio.sleep(3600)  # never reads again

async def main(host, port, n, stall):
    base = f"http://{host}:{port}/"
    jobs = [asyncio.ensure_future(reader(base)) for _ in range(n)]
    if stall:
        jobs.append(asyncio.ensure_future(stalled(host, port)))
    stop = asyncio.Event()
    asyncio.get_running_loop().add_signal_handler(signal.SIGTERM, stop.set)
    await stop.wait()
    for j in jobs:
        j.cancel()
    print(json.dumps(stats), flush=True)

asyncio.run(main(sys.argv[1], int(sys.argv[2]), int(sys.argv[3]), sys.argv[4] == "1"))
'''


@dataclass
class Run:
    """One demo run's figures."""

    label: str
    lag: dict[str, float] = field(default_factory=dict)
    lags: list[float] = field(default_factory=list)
    period_s: float = 0.2
    cpu_s: float = 0.0  # the planner's CPU seconds to the end of its flight
    ticks: int = 0
    wall_s: float = 0.0
    load: tuple[float, float] = (0.0, 0.0)  # the machine's 1-minute load average at start, end
    rss_mb: list[float] = field(default_factory=list)
    conns: list[int] = field(default_factory=list)  # the planner's open map connections, sampled
    clients: dict[str, int] = field(default_factory=dict)


def mission_file(out: Path, drones: int, t_end_s: float) -> Path:
    """The demo mission with ``drones`` starts 11.5 m apart on the south edge, ending at t_end_s."""
    from cropduster.config import load_mission

    starts = [[12.0 + 11.5 * i, 10.0] for i in range(drones)]
    m = load_mission(
        DEMO_MISSION,
        overrides=[
            f"vehicles.count={drones}",
            f"vehicles.initial_m={json.dumps(starts)}",
            f"run.t_end_s={t_end_s:g}",
        ],
    )
    path = out / f"mission-{drones}-{t_end_s:g}.toml"
    path.write_text(m.to_toml())
    return path


def rss_mb(pid: int) -> float | None:
    """A process's resident set (VmRSS) in MB, None once it is gone."""
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024
    except OSError:
        return None
    return None


def map_connections(pid: int, port: int) -> int:
    """The established TCP connections on the map's port that process ``pid`` still holds (a
    connection the server closed, even one whose unread bytes linger in the kernel, is not)."""
    out = subprocess.run(
        ["ss", "-Htnp", "state", "established", f"( sport = :{port} )"], capture_output=True, text=True
    ).stdout
    return sum(f"pid={pid}," in line for line in out.splitlines())


def demo_run(
    label: str, mission: Path, out: Path, speedup: float, clients: int, stall: bool, every_s: float
) -> Run:
    """One `cropduster demo --web`, the clients started when it prints the map's URL."""
    shutil.rmtree(out, ignore_errors=True)
    cmd = [sys.executable, "-c", DEMO, "demo", "--mission", str(mission), "--out", str(out)]
    cmd += ["--speedup", f"{speedup:g}", "--web", "127.0.0.1:0"]
    run, t0 = Run(label), time.monotonic()
    run.load = (os.getloadavg()[0], 0.0)
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
    url: list[str] = []
    seen = threading.Event()

    def lines() -> None:  # the demo's stdout: the URL line, then drained to the end
        assert proc.stdout is not None
        for line in proc.stdout:
            if URL_MARK in line and not url:
                url.append(line.split(URL_MARK, 1)[1].strip())
                seen.set()

    reader = threading.Thread(target=lines, daemon=True)
    reader.start()
    client, port = None, 0
    try:
        while proc.poll() is None:
            if seen.is_set() and client is None:
                host, port_text = url[0].split("//", 1)[1].split("/", 1)[0].rsplit(":", 1)
                port = int(port_text)
                if clients or stall:
                    client_cmd = [
                        sys.executable,
                        "-c",
                        CLIENTS,
                        host,
                        port_text,
                        str(clients),
                        str(int(stall)),
                    ]
                    client = subprocess.Popen(client_cmd, stdout=subprocess.PIPE, text=True)
            if (v := rss_mb(proc.pid)) is not None:
                run.rss_mb.append(v)
                if port:
                    run.conns.append(map_connections(proc.pid, port))
            time.sleep(every_s)
    finally:
        if proc.poll() is None:
            proc.kill()  # interrupted: its emulator ends with it (PR_SET_PDEATHSIG)
        if client is not None:
            client.terminate()
            text, _ = client.communicate(timeout=10)
            run.clients = json.loads(text.strip().splitlines()[-1]) if text.strip() else {}
    run.wall_s, run.load = time.monotonic() - t0, (run.load[0], os.getloadavg()[0])
    reader.join(5)
    if proc.wait() != 0:
        raise SystemExit(f"bench/web.py: {label}: cropduster demo exited {proc.returncode} ({out})")
    summary = json.loads((out / "summary.json").read_text())
    run.lag, run.ticks, run.period_s = summary["lag_s"], int(summary["ticks"]), float(summary["period_s"])
    if (out / "flight.json").exists():
        flight = json.loads((out / "flight.json").read_text())
        run.lags, run.cpu_s = flight["lags"], float(flight["cpu_s"])
    return run


def show(run: Run) -> None:
    """One run's lines: its lag and what the browsers read, its late ticks, RSS, connections."""
    c = run.clients
    seen = f"{c.get('messages', 0):>6} msgs {int(c.get('bytes', 0)) / 1e6:6.1f} MB" if c else f"{'-':>20}"
    print(
        f"{run.label:<18}{run.ticks:>6}{run.lag['median']:>8.3f}{run.lag['p99']:>8.3f}"
        f"{run.lag['max']:>8.3f}{run.cpu_s:>7.1f}s{run.wall_s:>6.0f}s"
        f" {run.load[0]:>5.1f}{run.load[1]:>5.1f} {seen}"
    )
    if run.lags:
        lags = np.array(run.lags)
        late = np.flatnonzero(lags >= np.percentile(lags, 99))
        at = " ".join(f"{k * run.period_s:.0f}" for k in late[:12])
        print(f"{'':<18}late ticks (>= p99) at mission s: {at}")
    print(f"{'':<18}RSS MB: {' '.join(f'{v:.0f}' for v in run.rss_mb)}")
    if any(run.conns):
        print(f"{'':<18}map connections: {' '.join(str(n) for n in run.conns)}")


def stall_cut_s(run: Run, clients: int, every_s: float) -> float | None:
    """Wall seconds from the stalled client's connection (clients + 1 open) to its cut (clients)."""
    full = [k for k, n in enumerate(run.conns) if n == clients + 1]
    after = [k for k, n in enumerate(run.conns) if full and k > full[0] and n <= clients]
    return (after[0] - full[0]) * every_s if after else None


def main(args: argparse.Namespace) -> None:
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    mission = mission_file(out, args.drones, args.t_end)
    n = args.clients
    kinds = [("no browser", 0, False), (f"{n} browsers", n, False), (f"{n} + 1 stalled", n, True)]
    runs: dict[str, list[Run]] = {k[0]: [] for k in kinds}
    print(
        f"bench/web.py: cropduster demo --web, {args.drones} drones, t_end {args.t_end:g} s at "
        f"speedup {args.speedup:g}, {args.rounds} rounds; lag in mission s (summary.json lag_s)"
    )
    print(
        f"{'run':<18}{'ticks':>6}{'lag p50':>8}{'p99':>8}{'max':>8}{'CPU':>8}{'wall':>7}"
        "  load   browsers read"
    )
    for r in range(args.rounds):  # interleaved, the order turned each round
        for label, clients, stall in kinds if r % 2 == 0 else kinds[::-1]:
            where = out / f"run-{r}-{clients}{'-stalled' if stall else ''}"
            run = demo_run(label, mission, where, args.speedup, clients, stall, args.every)
            runs[label].append(run)
            show(run)
    p99 = {k: float(np.median([r.lag["p99"] for r in v])) for k, v in runs.items()}
    base = p99[kinds[0][0]]
    for label, _, _ in kinds[1:]:
        print(
            f"command lag p99, median of {args.rounds} rounds: {label} {p99[label]:.3f} s, no browser "
            f"{base:.3f} s: ratio {p99[label] / base:.2f} ({(p99[label] - base) / base:+.0%})"
        )
    cpu = {k: float(np.median([r.cpu_s for r in v])) for k, v in runs.items()}
    for label, _, _ in kinds[1:]:
        print(
            f"planner CPU to the end of the flight, median: {label} {cpu[label]:.1f} s, no browser "
            f"{cpu[kinds[0][0]]:.1f} s: {(cpu[label] - cpu[kinds[0][0]]) / cpu[kinds[0][0]]:+.1%}"
        )
    for label, _, stall in kinds:
        ends = [r.rss_mb[-1] for r in runs[label]]
        peaks = [max(r.rss_mb) for r in runs[label]]
        cut = [stall_cut_s(r, n, args.every) for r in runs[label]] if stall else []
        print(
            f"{label}: planner RSS at the end {' '.join(f'{v:.0f}' for v in ends)} MB, peak "
            f"{' '.join(f'{v:.0f}' for v in peaks)} MB"
            + (f"; the stalled client cut after {cut} s wall" if stall else "")
        )


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    ap.add_argument("--drones", type=int, default=16)
    ap.add_argument("--clients", type=int, default=10)
    ap.add_argument("--t-end", type=float, default=100.0, help="mission seconds of each run")
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--speedup", type=float, default=2.0)
    ap.add_argument("--every", type=float, default=2.0, help="wall seconds between RSS samples")
    ap.add_argument("--out", default="bench-web")
    main(ap.parse_args())
