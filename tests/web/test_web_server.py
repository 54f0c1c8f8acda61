"""LiveMap without a browser: the token, the bind warning, read-only routes, latest-state-wins
pacing, and a WebSocket client that stops reading (dropped, the publisher never waits)."""

from __future__ import annotations

import asyncio
import json
import logging
import re
import time

import aiohttp
import numpy as np
import pytest

from cropduster.web import server
from cropduster.web.server import STATIC, LiveMap, parse_web_address
from cropduster.web.state import FieldView, MapState

FIELD = FieldView(
    name="t",
    polygon=[[0, 0], [10, 0], [10, 10], [0, 0]],
    no_spray=[],
    bounds=(0.0, 0.0, 10.0, 10.0),
    drones=1,
    footprint_radius_m=1.0,
)


def state(t: float, goals: int = 0) -> MapState:
    return MapState(t_s=t, drones=[], goals=[[12345.678, 12345.678]] * goals)


async def _get(session: aiohttp.ClientSession, url: str) -> tuple[int, str]:
    async with session.get(url) as r:
        return r.status, await r.text()


def test_a_token_protected_map_refuses_every_route_without_it():
    async def go():
        lm = LiveMap(FIELD, token="s3cret")
        url = await lm.start()
        base = f"http://127.0.0.1:{lm.port}"
        try:
            assert url == f"{base}/?token=s3cret"
            async with aiohttp.ClientSession() as s:
                for path in ("/", "/map.js", "/map.css", "/api/run", "/ws"):
                    assert (await _get(s, base + path))[0] == 403, path
                    assert (await _get(s, base + path + "?token=wrong"))[0] == 403, path
                status, text = await _get(s, f"{base}/?token=s3cret")
                assert status == 200 and "<canvas" in text
                async with s.ws_connect(f"{base}/ws?token=s3cret") as ws:
                    first = json.loads((await ws.receive(timeout=5)).data)
                assert first["type"] == "field" and first["data"]["name"] == "t"
        finally:
            await lm.stop()

    asyncio.run(go())


def test_it_binds_loopback_by_default_and_warns_on_another_address(caplog):
    async def go(host: str | None):
        lm = LiveMap(FIELD) if host is None else LiveMap(FIELD, host)
        await lm.start()
        await lm.stop()
        return lm

    with caplog.at_level(logging.WARNING, logger="cropduster.web.server"):
        assert asyncio.run(go(None)).host == "127.0.0.1"
        assert caplog.records == []
        asyncio.run(go("0.0.0.0"))
    assert len(caplog.records) == 1 and "0.0.0.0" in caplog.records[0].getMessage()
    assert "no --web-token" in caplog.records[0].getMessage()


def test_the_page_is_read_only_and_needs_nothing_from_the_network():
    async def go():
        lm = LiveMap(FIELD)
        await lm.start()
        base = f"http://127.0.0.1:{lm.port}"
        try:
            async with aiohttp.ClientSession() as s:
                async with s.post(base + "/api/run", data=b"x") as r:
                    assert r.status == 405
                assert (await _get(s, base + "/api/frame?t=1"))[0] == 404  # no playback source
                async with s.ws_connect(base + "/ws") as ws:
                    await ws.receive(timeout=5)
                    await ws.send_str('{"command": "land"}')  # discarded
                    lm.publish(state(1.0))
                    msg = json.loads((await ws.receive(timeout=5)).data)
                    assert msg["type"] == "state" and msg["data"]["t_s"] == 1.0
        finally:
            await lm.stop()

    asyncio.run(go())
    for name in ("index.html", "map.js", "map.css"):
        text = (STATIC / name).read_text()
        assert not re.search(r"(https?:)?//[a-z0-9.-]+\.[a-z]{2,}/", text), name  # no CDN, no tiles
    js = (STATIC / "map.js").read_text()
    assert "method" not in js and ".send(" not in js  # the page only GETs and listens


def test_the_latest_state_wins_at_most_five_a_second():
    async def go():
        lm = LiveMap(FIELD)
        await lm.start()
        try:
            async with aiohttp.ClientSession() as s, s.ws_connect(f"http://127.0.0.1:{lm.port}/ws") as ws:
                await ws.receive(timeout=5)  # the field
                got: list[float] = []
                slow: list[float] = []

                async def read():
                    while True:
                        m = json.loads((await ws.receive()).data)
                        if m["type"] == "state" and "t_s" in m["data"]:
                            got.append(m["data"]["t_s"])
                        elif m["type"] == "state":  # the slow part alone
                            assert set(m["data"]) == {"readings", "cells", "interventions", "estimate"}
                            slow.append(time.monotonic())

                reader = asyncio.get_running_loop().create_task(read())
                t0 = time.monotonic()
                k = 0
                while time.monotonic() - t0 < 2.0:  # 100 Hz for 2 s
                    k += 1
                    lm.publish(state(float(k)))
                    await asyncio.sleep(0.01)
                await asyncio.sleep(0.5)
                reader.cancel()
            return k, got, slow
        finally:
            await lm.stop()

    k, got, slow = asyncio.run(go())
    assert k > 100
    assert 2 <= len(slow) <= 4 and min(np.diff(slow)) > 0.9  # the heavy part about once a second
    assert 5 <= len(got) <= 2.5 * 5 + 2  # paced at 5 Hz, not one per publish
    assert got == sorted(got) and got[-1] == float(k)  # the newest is what arrives last


def test_a_browser_that_stops_reading_is_dropped_and_never_slows_the_publisher(monkeypatch):
    goals = 20_000  # ~400 kB of JSON a state: the socket buffers fill in a second or two
    encoded: list[str] = []  # the kinds of message encoded, in order
    real_to_json = server.to_json

    def counting_to_json(kind, value):
        encoded.append(kind)
        return real_to_json(kind, value)

    monkeypatch.setattr(server, "to_json", counting_to_json)

    async def go():
        lm = LiveMap(FIELD, send_timeout_s=1.0, state_hz=20.0)
        await lm.start()
        try:
            reader, writer = await asyncio.open_connection("127.0.0.1", lm.port)
            writer.write(
                b"GET /ws HTTP/1.1\r\nHost: x\r\nUpgrade: websocket\r\nConnection: Upgrade\r\n"
                b"Sec-WebSocket-Key: dGhlIHNhbXBsZSBub25jZQ==\r\nSec-WebSocket-Version: 13\r\n\r\n"
            )
            await writer.drain()
            assert b"101" in await reader.readline()  # upgraded; from now on nothing is read
            t0, k, in_publish = time.monotonic(), 0, 0
            while time.monotonic() - t0 < 8.0 and lm.dropped == 0:
                k += 1
                before = len(encoded)
                lm.publish(state(float(k), goals))
                in_publish += len(encoded) - before
                await asyncio.sleep(0.02)
            await asyncio.sleep(0.2)
            writer.close()
            return lm.dropped, lm.clients, in_publish, len(encoded)
        finally:
            await lm.stop()

    dropped, clients, in_publish, encodes = asyncio.run(go())
    assert dropped == 1 and clients == 0
    # publish stores a reference: the states are encoded in the sender, never inside publish
    assert in_publish == 0 and encodes > 0


@pytest.mark.parametrize(
    "text, want",
    [
        ("127.0.0.1:8765", ("127.0.0.1", 8765)),
        ("8080", ("127.0.0.1", 8080)),
        ("0.0.0.0:0", ("0.0.0.0", 0)),
        ("[::1]:9000", ("::1", 9000)),
    ],
)
def test_web_addresses_parse(text, want):
    assert parse_web_address(text) == want


@pytest.mark.parametrize("text", ["host", "host:", ":80", "h:99999", "h:-1"])
def test_bad_web_addresses_are_refused_by_name(text):
    with pytest.raises(ValueError, match="--web"):
        parse_web_address(text)


def test_stop_is_prompt_with_browsers_connected_even_one_that_stopped_reading():
    async def go():
        lm = LiveMap(FIELD, send_timeout_s=60.0)
        await lm.start()
        s = aiohttp.ClientSession()
        ws = await s.ws_connect(f"http://127.0.0.1:{lm.port}/ws")
        reader, writer = await asyncio.open_connection("127.0.0.1", lm.port)
        writer.write(
            b"GET /ws HTTP/1.1\r\nHost: x\r\nUpgrade: websocket\r\nConnection: Upgrade\r\n"
            b"Sec-WebSocket-Key: dGhlIHNhbXBsZSBub25jZQ==\r\nSec-WebSocket-Version: 13\r\n\r\n"
        )
        await writer.drain()
        for k in range(40):  # enough to fill the stalled socket's buffers
            lm.publish(state(float(k), 20_000))
            await asyncio.sleep(0.05)
        assert lm.clients == 2
        t0 = time.monotonic()
        await lm.stop()
        took = time.monotonic() - t0
        closed = await ws.receive(timeout=5)
        while closed.type == aiohttp.WSMsgType.TEXT:  # the states sent before the close
            closed = await ws.receive(timeout=5)
        await s.close()
        writer.close()
        return took, closed.type

    took, kind = asyncio.run(go())
    assert took < 4.0
    assert kind in (aiohttp.WSMsgType.CLOSE, aiohttp.WSMsgType.CLOSED, aiohttp.WSMsgType.CLOSING)


def test_stop_sends_each_browser_the_last_state_first():
    async def go():
        lm = LiveMap(FIELD)
        await lm.start()
        async with aiohttp.ClientSession() as s, s.ws_connect(f"http://127.0.0.1:{lm.port}/ws") as ws:
            assert json.loads((await ws.receive(timeout=5)).data)["type"] == "field"
            lm.publish(state(1.0))
            await asyncio.sleep(0.05)  # sent at once; the sender now waits out its 0.2 s
            lm.publish(state(2.0))  # the run's end, inside the sender's pause
            await lm.stop()
            got = []
            while (m := await ws.receive(timeout=5)).type == aiohttp.WSMsgType.TEXT:
                got.append(json.loads(m.data))
        return [g["data"]["t_s"] for g in got if g["type"] == "state" and "t_s" in g["data"]]

    assert asyncio.run(go())[-1] == 2.0
