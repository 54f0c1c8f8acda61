"""What the live map costs a planner: a 10 Hz tick publishing a 16-drone state, with N browsers.

The planner here is a stand-in on the real LiveFeed and LiveMap: an asyncio loop ticking every
0.1 s (wall) that does ``--work-ms`` of numpy work (a controller step), then ``LiveFeed.tick``
with 16 drones' link states, a decision record (goals moved every 10 s, rules coming and going)
and, when ``heat_due()``, a 2572-point estimate, as the service would. Browsers are aiohttp
WebSocket clients in another process (they read and parse every message, as a page does), plus
one client that upgrades and then never reads. Three phases of ``--seconds`` each, repeated
``--rounds`` times interleaved: no browser, N reading browsers, N reading browsers + the
stalled one.

Prints per phase: tick lag p50/p99/max (how late each tick started), the feed's cost per tick
(build the state and publish) and publish()'s alone, messages sent, browsers dropped, and the
process's RSS every 2 s (flat: nothing queues for a browser).

    python bench/web_feed.py [--clients 10] [--drones 16] [--seconds 10] [--rounds 3] [--work-ms 5]
"""

from __future__ import annotations

import argparse
import asyncio
import os
import subprocess
import sys
import time
from types import SimpleNamespace

import numpy as np
from shapely.geometry import box

from cropduster.link.vehicle import VehicleState
from cropduster.web.feed import LiveFeed
from cropduster.web.server import LiveMap
from cropduster.web.state import FieldView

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


def bench_mission(drones: int) -> SimpleNamespace:
    """What LiveFeed reads of a mission: a 400 m x 300 m field, the demo's 60 x 45 grid."""
    return SimpleNamespace(
        field=SimpleNamespace(polygon=box(0.0, 0.0, 400.0, 300.0)),
        model=SimpleNamespace(nx=60, ny=45),
        vehicles=SimpleNamespace(count=drones, footprint_radius_m=10.0),
    )


def field_view(drones: int) -> FieldView:
    return FieldView(
        name="bench",
        polygon=[[0, 0], [400, 0], [400, 300], [0, 300], [0, 0]],
        no_spray=[],
        bounds=(0.0, 0.0, 400.0, 300.0),
        drones=drones,
        footprint_radius_m=10.0,
    )


class Team:
    """Drones on a random walk, goals moved every goal period (10 s), a rule that comes and
    goes: the inputs a service gives LiveFeed.tick each tick."""

    def __init__(self, n: int, rng: np.random.Generator) -> None:
        self.rng = rng
        self.states = [
            VehicleState(
                system_id=i + 1,
                mode="GUIDED",
                armed=True,
                x_m=float(x),
                y_m=float(y),
                alt_m=4.0,
                battery_pct=80.0,
            )
            for i, (x, y) in enumerate(rng.uniform(20, 280, (n, 2)))
        ]
        self.goals = rng.uniform(20, 280, (n, 2))
        self.points = rng.uniform((0, 0), (400, 300), (2572, 2))

    def step(self, k: int) -> dict:
        n = len(self.states)
        for i, s in enumerate(self.states):
            s.vx_m_s, s.vy_m_s = (float(v) for v in self.rng.normal(0, 3, 2))
            s.x_m = float(np.clip(s.x_m + s.vx_m_s * 0.1, 0, 400))
            s.y_m = float(np.clip(s.y_m + s.vy_m_s * 0.1, 0, 300))
            s.spray_rate = 0.5 if (i + k // 50) % 2 else 0.0
        if k % 100 == 0:
            self.goals = self.rng.uniform(20, 280, (n, 2))
        rules = [
            {"rule": "footprint_off_field", "vehicle": i, "detail": ""}
            for i in range(n)
            if (i + k // 30) % 7 == 0
        ]
        return {
            "t": k * 0.1,
            "estimate": {"points": 2572, "sum": 1.0, "max": 1.0, "amount": 1.0},
            "goals_m": self.goals.tolist(),
            "in_coverage": [True] * n,
            "interventions": rules,
        }


async def phase(lm: LiveMap, seconds: float, drones: int, work_ms: float, rng) -> dict:
    """One phase: 10 Hz ticks, each ``work_ms`` of a controller step then ``LiveFeed.tick``."""
    period, lags, costs, pub, rss = 0.1, [], [], [], []
    feed, team = LiveFeed(lm, bench_mission(drones)), Team(drones, rng)
    publish = lm.publish

    def timed(state) -> None:
        c = time.perf_counter()
        publish(state)
        pub.append(time.perf_counter() - c)

    lm.publish = timed  # type: ignore[method-assign]
    t0 = time.monotonic()
    sent0, dropped0, k = lm.sent, lm.dropped, 0
    a = rng.normal(size=(200, 200))
    while (now := time.monotonic()) - t0 < seconds:
        due = t0 + k * period
        if now < due:
            await asyncio.sleep(due - now)
        lags.append(max(time.monotonic() - due, 0.0))
        w_end = time.perf_counter() + work_ms / 1000
        while time.perf_counter() < w_end:  # the controller's step
            a = np.tanh(a @ a.T * 1e-3)
        rec = team.step(k)
        density = (team.points, rng.uniform(0, 10, len(team.points))) if feed.heat_due() else None
        c = time.perf_counter()
        feed.tick(
            k * period,
            rec,
            team.states,
            tank_pct=[50.0] * drones,
            last_telemetry_s=[k * period - 0.1] * drones,
            lag_s=lags[-1],
            density=density,
        )
        costs.append(time.perf_counter() - c)
        if k % 20 == 0:
            rss.append(rss_mb())
        k += 1
        await asyncio.sleep(0)
    lm.publish = publish  # type: ignore[method-assign]
    lags_a, costs_a, pub_a = np.array(lags) * 1000, np.array(costs) * 1e6, np.array(pub) * 1e6
    return {
        "ticks": k,
        "lag_p50_ms": np.percentile(lags_a, 50),
        "lag_p99_ms": np.percentile(lags_a, 99),
        "lag_max_ms": lags_a.max(),
        "feed_mean_us": costs_a.mean(),
        "feed_p99_us": np.percentile(costs_a, 99),
        "publish_mean_us": pub_a.mean(),
        "publish_max_us": pub_a.max(),
        "sent": lm.sent - sent0,
        "dropped": lm.dropped - dropped0,
        "clients": lm.clients,
        "rss_mb": rss,
    }


async def main(args: argparse.Namespace) -> None:
    rng = np.random.default_rng(1)
    lm = LiveMap(field_view(args.drones), send_timeout_s=args.send_timeout)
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
    print(
        f"LiveMap bench: {args.drones} drones, 10 Hz ticks of {args.work_ms:g} ms work, "
        f"{args.rounds} rounds of {args.seconds:g} s a phase, send timeout {args.send_timeout:g} s"
    )
    print(
        f"{'phase':<18}{'ticks':>6}{'lag p50':>9}{'p99':>8}{'max':>8}{'feed.tick':>11}{'p99':>8}"
        f"{'publish':>9}{'max':>7}{'sent':>7}{'drop':>5}  RSS MB every 2 s"
    )
    for label in labels:
        for r in rows[label]:
            rss = " ".join(f"{v:.0f}" for v in r["rss_mb"])
            print(
                f"{label:<18}{r['ticks']:>6}{r['lag_p50_ms']:>7.2f}ms{r['lag_p99_ms']:>6.2f}ms"
                f"{r['lag_max_ms']:>6.1f}ms{r['feed_mean_us']:>9.0f}us{r['feed_p99_us']:>6.0f}us"
                f"{r['publish_mean_us']:>7.1f}us{r['publish_max_us']:>5.0f}us"
                f"{r['sent']:>7}{r['dropped']:>5}  {rss}"
            )
    base = float(np.median([r["lag_p99_ms"] for r in rows[labels[0]]]))
    for label in labels[1:]:
        p99 = float(np.median([r["lag_p99_ms"] for r in rows[label]]))
        rss = [v for r in rows[label] for v in r["rss_mb"]]
        print(
            f"{label}: tick lag p99 (median of rounds) {p99:.2f} ms against {base:.2f} ms with no "
            f"browser ({(p99 - base) / base:+.0%}); RSS {rss[0]:.0f} -> {rss[-1]:.0f} MB"
        )


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--clients", type=int, default=10)
    ap.add_argument("--drones", type=int, default=16)
    ap.add_argument("--seconds", type=float, default=10.0)
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--work-ms", type=float, default=5.0)
    ap.add_argument("--send-timeout", type=float, default=5.0)
    asyncio.run(main(ap.parse_args()))
