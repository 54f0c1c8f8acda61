"""What the live map costs a planner: a 10 Hz tick publishing a 16-drone state, with N browsers.

The planner here is a stand-in on the real LiveMap: an asyncio loop ticking every 0.1 s (wall)
that does ``--work-ms`` of numpy work (a controller step), builds a 16-drone MapState and calls
``publish`` (and ``publish_heat`` with a lazy 60 x 45 grid callable). Browsers are aiohttp
WebSocket clients in another process (they read and parse every message, as a page does), plus
one client that upgrades and then never reads. Three phases of ``--seconds`` each, repeated
``--rounds`` times interleaved: no browser, N reading browsers, N reading browsers + the
stalled one.

Prints per phase: tick lag p50/p99/max (how late each tick started), publish() cost, messages
sent, browsers dropped, and the process's RSS every 2 s (flat: nothing queues for a browser).

    python bench/web.py [--clients 10] [--drones 16] [--seconds 10] [--rounds 3] [--work-ms 5]
"""

from __future__ import annotations

import argparse
import asyncio
import os
import subprocess
import sys
import time

import numpy as np

from cropduster.web.server import LiveMap
from cropduster.web.state import (
    DroneView,
    FieldView,
    Grid,
    HeatLayers,
    InterventionView,
    MapState,
    ReadingView,
)

CLIENTS = r"""
import asyncio, json, sys
import aiohttp

async def reader(url):
    async with aiohttp.ClientSession() as s, s.ws_connect(url, max_msg_size=0) as ws:
        async for m in ws:
            json.loads(m.data)

async def stalled(host, port):
    r, w = await asyncio.open_connection(host, port)
    w.write(b"GET /ws HTTP/1.1\r\nHost: x\r\nUpgrade: websocket\r\nConnection: Upgrade\r\n"
            b"Sec-WebSocket-Key: dGhlIHNhbXBsZSBub25jZQ==\r\nSec-WebSocket-Version: 13\r\n\r\n")
    await w.drain()
    await asyncio.sleep(3600)  # never reads a byte again

async def main(port, n, stall):
    url = f"http://127.0.0.1:{port}/ws"
    jobs = [reader(url) for _ in range(n)] + ([stalled("127.0.0.1", port)] if stall else [])
    await asyncio.gather(*jobs, return_exceptions=True)

asyncio.run(main(int(sys.argv[1]), int(sys.argv[2]), sys.argv[3] == "1"))
"""


def rss_mb() -> float:
    with open("/proc/self/statm") as fh:
        return int(fh.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 1e6


def field_view() -> FieldView:
    return FieldView(name="bench", polygon=[[0, 0], [400, 0], [400, 300], [0, 300], [0, 0]], no_spray=[],
                     bounds=(0.0, 0.0, 400.0, 300.0), drones=16, footprint_radius_m=10.0)


def make_state(t: float, n: int, rng: np.random.Generator) -> MapState:
    """A state of the size a 16-drone run publishes: tracks, cells, 150 readings, 50 log lines."""
    xy = rng.uniform(0, 300, (n, 2))
    drones = [DroneView(index=i, sysid=i + 1, x_m=float(x), y_m=float(y), heading_deg=90.0,
                        mode="GUIDED", armed=True, pump=bool(i % 2), pump_fraction=0.5, tank_pct=50.0,
                        battery_pct=80.0, link_age_s=0.1,
                        track=np.round(xy[i] + rng.normal(0, 5, (30, 2)), 2).tolist())
              for i, (x, y) in enumerate(xy)]
    cells = [np.round(xy[i] + rng.normal(0, 20, (8, 2)), 2).tolist() for i in range(n)]
    readings = [ReadingView(float(x), float(y), float(v)) for (x, y), v in
                zip(rng.uniform(0, 300, (150, 2)), rng.uniform(0, 40, 150), strict=True)]
    log = [InterventionView(t - k, "footprint_off_field", k % n) for k in range(50)]
    return MapState(t_s=t, drones=drones, goals=np.round(xy, 3).tolist(), cells=cells,
                    readings=readings, interventions=log, lag_s=0.01)


def heat(rng: np.random.Generator) -> HeatLayers:
    b = (0.0, 0.0, 400.0, 300.0)
    return HeatLayers(0.0, *(Grid.from_array(rng.uniform(0, 10, (45, 60)), b) for _ in range(3)))


async def phase(lm: LiveMap, seconds: float, drones: int, work_ms: float, rng) -> dict:
    period, lags, costs, rss = 0.1, [], [], []
    t0 = time.monotonic()
    sent0, dropped0, k = lm.sent, lm.dropped, 0
    a = rng.normal(size=(200, 200))
    held = None
    while (now := time.monotonic()) - t0 < seconds:
        due = t0 + k * period
        if now < due:
            await asyncio.sleep(due - now)
        lags.append(max(time.monotonic() - due, 0.0))
        w_end = time.perf_counter() + work_ms / 1000
        while time.perf_counter() < w_end:  # the controller's step
            a = np.tanh(a @ a.T * 1e-3)
        st = make_state(k * period, drones, rng)
        c = time.perf_counter()
        lm.publish(st)
        costs.append(time.perf_counter() - c)
        held = st  # the previous state is freed here, by the caller, not inside publish()
        if k % 10 == 0:
            lm.publish_heat(lambda: heat(rng))
        if k % 20 == 0:
            rss.append(rss_mb())
        k += 1
        await asyncio.sleep(0)
    del held
    lags_a, costs_a = np.array(lags) * 1000, np.array(costs) * 1e6
    return {"ticks": k, "lag_p50_ms": np.percentile(lags_a, 50), "lag_p99_ms": np.percentile(lags_a, 99),
            "lag_max_ms": lags_a.max(), "publish_mean_us": costs_a.mean(),
            "publish_max_us": costs_a.max(), "sent": lm.sent - sent0, "dropped": lm.dropped - dropped0,
            "clients": lm.clients, "rss_mb": rss}


async def main(args: argparse.Namespace) -> None:
    rng = np.random.default_rng(1)
    lm = LiveMap(field_view(), send_timeout_s=args.send_timeout)
    await lm.start()
    labels = ("no browser", f"{args.clients} browsers", f"{args.clients} + 1 stalled")
    rows: dict[str, list[dict]] = {k: [] for k in labels}
    try:
        for _ in range(args.rounds):  # interleaved: a busy machine's load changes under a phase
            for label, n, stall in zip(labels, (0, args.clients, args.clients), ("0", "0", "1"), strict=True):
                proc = None
                if n:
                    cmd = [sys.executable, "-c", CLIENTS, str(lm.port), str(n), stall]
                    proc = subprocess.Popen(cmd)
                    t_wait = time.monotonic()
                    while lm.clients < n + int(stall) and time.monotonic() - t_wait < 20:
                        await asyncio.sleep(0.1)
                rows[label].append(await phase(lm, args.seconds, args.drones, args.work_ms, rng))
                if proc is not None:
                    proc.kill()
                    proc.wait()
                while lm.clients:
                    await asyncio.sleep(0.1)
    finally:
        await lm.stop()
    print(f"LiveMap bench: {args.drones} drones, 10 Hz ticks of {args.work_ms:g} ms work, "
          f"{args.rounds} rounds of {args.seconds:g} s a phase, send timeout {args.send_timeout:g} s")
    print(f"{'phase':<18}{'ticks':>6}{'lag p50':>9}{'p99':>8}{'max':>8}{'publish':>10}{'max':>8}"
          f"{'sent':>7}{'drop':>5}  RSS MB every 2 s")
    for label in labels:
        for r in rows[label]:
            rss = " ".join(f"{v:.0f}" for v in r["rss_mb"])
            print(f"{label:<18}{r['ticks']:>6}{r['lag_p50_ms']:>7.2f}ms{r['lag_p99_ms']:>6.2f}ms"
                  f"{r['lag_max_ms']:>6.1f}ms{r['publish_mean_us']:>8.1f}us{r['publish_max_us']:>6.0f}us"
                  f"{r['sent']:>7}{r['dropped']:>5}  {rss}")
    base = float(np.median([r["lag_p99_ms"] for r in rows[labels[0]]]))
    for label in labels[1:]:
        p99 = float(np.median([r["lag_p99_ms"] for r in rows[label]]))
        rss = [v for r in rows[label] for v in r["rss_mb"]]
        print(f"{label}: tick lag p99 (median of rounds) {p99:.2f} ms against {base:.2f} ms with no "
              f"browser ({(p99 - base) / base:+.0%}); RSS {rss[0]:.0f} -> {rss[-1]:.0f} MB")


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--clients", type=int, default=10)
    ap.add_argument("--drones", type=int, default=16)
    ap.add_argument("--seconds", type=float, default=10.0)
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--work-ms", type=float, default=5.0)
    ap.add_argument("--send-timeout", type=float, default=5.0)
    asyncio.run(main(ap.parse_args()))
