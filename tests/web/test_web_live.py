"""`fly --web`: the live map served while the planner flies the emulator, read over a real
WebSocket on 127.0.0.1 (the browser tests of the page itself are tests/web/test_web_browser.py),
with `--web-tiles`: the page is told the tiles that cover the field (test_web_tiles.py)."""

from __future__ import annotations

import asyncio
import json
import re

import aiohttp
from shapely.geometry import Point, Polygon

from tests.service_helpers import (
    FIELD,
    fly_command,
    free_udp_port,
    start_planner,
    start_world,
    stop,
    wait_line,
    write_mission,
)
from tests.web.test_web_tiles import expected_tiles

TILES = "http://127.0.0.1:9/tiles/{z}/{x}/{y}.png"  # never fetched here: no browser


async def _watch(url: str, want_states: int, timeout_s: float) -> list[dict]:
    """The state messages a page receives, until `want_states` of them (or the timeout)."""
    states: list[dict] = []
    ws_url = re.sub(r"^http", "ws", url.split("?")[0].rstrip("/")) + "/ws?" + url.partition("?")[2]
    async with aiohttp.ClientSession() as session:
        async with session.ws_connect(ws_url) as ws:
            end = asyncio.get_running_loop().time() + timeout_s
            while len(states) < want_states and asyncio.get_running_loop().time() < end:
                msg = await ws.receive(timeout=max(0.1, end - asyncio.get_running_loop().time()))
                if msg.type != aiohttp.WSMsgType.TEXT:
                    break
                m = json.loads(msg.data)
                if m.get("type") == "field":
                    states.append({"field": m["data"]})
                if m.get("type") == "state" and "drones" in m["data"]:
                    states.append(m["data"])
        async with session.get(url.split("?")[0]) as page:  # without the token
            refused = page.status
    return [*states, {"refused_status": refused}]


def test_fly_serves_the_live_map_of_the_team_it_flies(tmp_path) -> None:
    mission = write_mission(tmp_path, t_end=600.0)
    port = free_udp_port()
    th = start_world(mission, tmp_path / "emu", port)
    try:
        web = ["--web", "127.0.0.1:0", "--web-token", "s3cret", "--web-tiles", TILES]
        cmd = fly_command(mission, th, tmp_path / "run", port, *web)
        proc = start_planner(cmd)
        try:
            line = wait_line(proc, "live map at", timeout=90.0)
            url = line.split("live map at", 1)[1].strip()
            assert url.startswith("http://127.0.0.1:") and "token=s3cret" in url
            got = asyncio.run(_watch(url, want_states=80, timeout_s=60.0))
        finally:
            assert stop(proc) == 0
    finally:
        th.stop()
    refused = got.pop()["refused_status"]
    assert refused == 403  # the token is required
    field = got.pop(0)["field"]  # sent first, once
    zoom, want = expected_tiles(mission)
    tiles = field["basemap"]["tiles"]
    assert field["basemap"]["zoom"] == zoom and {(t["x"], t["y"]) for t in tiles} == want
    assert all(t["url"] == TILES.format(z=zoom, x=t["x"], y=t["y"]) for t in tiles)
    assert not any("field" in s for s in got)
    assert len(got) >= 20, f"only {len(got)} states in 60 s"
    times = [s["t_s"] for s in got]
    assert times == sorted(times) and times[-1] > times[0]  # the mission clock advances
    area = Polygon(FIELD).buffer(5.0)
    last = got[-1]["drones"]
    assert sorted(d["sysid"] for d in last) == [1, 2, 3, 4]
    for d in last:  # where the vehicles' own telemetry puts them: over the field
        assert d["x_m"] is not None and area.covers(Point(d["x_m"], d["y_m"])), d
    # each drone's farthest excursion on the map from where it was first shown
    spans = {}
    for s in got:
        for d in s["drones"]:
            if d["x_m"] is None:
                continue
            x0, y0, far = spans.get(d["index"], (d["x_m"], d["y_m"], 0.0))
            spans[d["index"]] = (x0, y0, max(far, abs(d["x_m"] - x0) + abs(d["y_m"] - y0)))
    assert max(far for *_, far in spans.values()) > 1.0, ("no drone moved on the map", times[0], times[-1])
    assert any(d["armed"] for d in last)
