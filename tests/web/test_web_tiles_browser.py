"""`cropduster view RUN_DIR --web-tiles URL` in headless Chromium: the browser asks a local tile
server (aiohttp on 127.0.0.1, every tile a magenta PNG) for exactly the tiles that cover the
field, by the OpenStreetMap formula from field.origin (tests/web/test_web_tiles.py), and draws
them under the field; without the flag the page asks nothing of any host but its own and no
magenta is drawn. Skipped without Chromium by test_web_browser's import (its one line)."""

from __future__ import annotations

import io
import os
import signal
import subprocess
import sys
import time
import urllib.parse
from pathlib import Path

import numpy as np
from aiohttp import web
from PIL import Image

from tests.web.test_web_browser import CHROMIUM_FLAGS, READY, LoopThread, browser  # noqa: F401  (skips)
from tests.web.test_web_fixture import FIXTURE, MISSION
from tests.web.test_web_tiles import expected_tiles

MAGENTA = (255, 0, 255)
LOADED = (
    "() => { const b = cropdusterMap.field.basemap;"
    " return !!b && cropdusterMap.tilesLoaded === b.tiles.length; }"
)


def _png() -> bytes:
    """One 256 px tile, all magenta."""
    buf = io.BytesIO()
    Image.new("RGB", (256, 256), MAGENTA).save(buf, format="PNG")
    return buf.getvalue()


class TileServer:
    """A tile server on 127.0.0.1 (aiohttp in a LoopThread) that keeps each (z, x, y) asked for."""

    def __init__(self) -> None:
        self.asked: list[tuple[int, int, int]] = []
        self.loop = LoopThread()
        self.body = _png()
        self.port = self.loop.run(self._start())

    async def _start(self) -> int:
        async def tile(request: web.Request) -> web.Response:
            m = request.match_info
            self.asked.append((int(m["z"]), int(m["x"]), int(m["y"])))
            return web.Response(body=self.body, content_type="image/png")

        app = web.Application()
        app.router.add_get("/tiles/{z}/{x}/{y}.png", tile)
        self.runner = web.AppRunner(app, access_log=None)
        await self.runner.setup()
        site = web.TCPSite(self.runner, "127.0.0.1", 0)
        await site.start()
        return int(self.runner.addresses[0][1])

    @property
    def template(self) -> str:
        return f"http://127.0.0.1:{self.port}/tiles/{{z}}/{{x}}/{{y}}.png"

    def close(self) -> None:
        self.loop.run(self.runner.cleanup())
        self.loop.close()


def _view(*extra: str) -> tuple[subprocess.Popen, str]:
    """`cropduster view` of the recorded run on a free port, and the URL it prints."""
    proc = subprocess.Popen(
        [sys.executable, "-m", "cropduster", "view", str(FIXTURE), "--web", "127.0.0.1:0", *extra],
        stdout=subprocess.PIPE,
        text=True,
        env=dict(os.environ, PYTHONUNBUFFERED="1"),
    )
    line = proc.stdout.readline() if proc.stdout else ""
    assert line.startswith("cropduster view: http://127.0.0.1:"), line
    return proc, line.split()[-1]


def _stop(proc: subprocess.Popen) -> None:
    proc.send_signal(signal.SIGINT)
    try:
        assert proc.wait(timeout=20) == 0
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()


def _magenta(png: Path) -> int:
    """How many pixels of the screenshot are the tiles' magenta."""
    a = np.asarray(Image.open(png).convert("RGB")).reshape(-1, 3).astype(int)
    return int((np.abs(a - np.array(MAGENTA)).max(axis=1) <= 8).sum())


CREDIT = (
    "() => { const c = document.getElementById('tiles-credit'); return c.hidden ? null : c.textContent; }"
)


def _watch(browser, url: str, shot: Path, until: str) -> tuple[list[str], str | None]:  # noqa: F811
    """Open the page, wait for `until`, screenshot the map; the URLs the page asked for, and
    the tiles' credit under the map (None: not shown)."""
    page = browser.new_page()
    asked: list[str] = []
    page.on("request", lambda r: asked.append(r.url))
    try:
        page.goto(url)
        page.wait_for_function(READY, timeout=20_000)
        page.wait_for_function(until, timeout=20_000)
        time.sleep(0.5)
        page.locator("#map").screenshot(path=str(shot))
        credit = page.evaluate(CREDIT)
    finally:
        page.close()
    return asked, credit


def test_with_web_tiles_the_browser_fetches_the_tiles_covering_the_field(browser, tmp_path):  # noqa: F811
    tiles = TileServer()
    try:
        proc, url = _view("--web-tiles", tiles.template)
        try:
            asked, credit = _watch(browser, url, tmp_path / "tiles.png", LOADED)
        finally:
            _stop(proc)
    finally:
        tiles.close()
    zoom, want = expected_tiles(MISSION)
    assert sorted(tiles.asked) == sorted((zoom, x, y) for x, y in want)  # each once, no other
    own = urllib.parse.urlsplit(url).netloc
    assert {urllib.parse.urlsplit(u).netloc for u in asked} == {own, f"127.0.0.1:{tiles.port}"}
    assert _magenta(tmp_path / "tiles.png") > 2000  # drawn: around the field and in its corners
    assert credit == f"map tiles: 127.0.0.1:{tiles.port}"  # the provider named under the map


def test_without_web_tiles_the_page_asks_no_other_host(browser, tmp_path):  # noqa: F811
    tiles = TileServer()
    try:
        proc, url = _view()
        try:
            asked, credit = _watch(
                browser, url, tmp_path / "plain.png", "() => cropdusterMap.heatVersion > 1"
            )
        finally:
            _stop(proc)
    finally:
        tiles.close()
    assert tiles.asked == []
    assert {urllib.parse.urlsplit(u).netloc for u in asked} == {urllib.parse.urlsplit(url).netloc}
    assert _magenta(tmp_path / "plain.png") == 0 and credit is None
