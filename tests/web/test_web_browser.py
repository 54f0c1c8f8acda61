"""The live map in a real browser: headless Chromium (Debian's ``chromium``) driven by
playwright pointed at it. A playback of the recorded run (tests/data/web-run) and a LiveMap fed
that run as a planner would: the drone markers' positions and pumps against the tlogs (read by
pymavlink), the heat map changing, an intervention listed, the token refused, screenshots in
the test's folder (and at $CROPDUSTER_WEB_SCREENSHOT when set, for docs/reference.md's figure).

Without a browser (or playwright) the whole module is skipped with one line saying how to
enable it; CROPDUSTER_CHROMIUM names another Chromium binary (a missing one: skipped).
"""

from __future__ import annotations

import asyncio
import os
import shutil
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from tests.web.test_web_fixture import T_END_S
from tests.web.test_web_playback import playback, reference_at

CHROMIUM_FLAGS = [
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
]


def find_browser() -> str | None:
    """$CROPDUSTER_CHROMIUM when set (only it), else the first Chromium on the PATH or in /usr/bin."""
    given = os.environ.get("CROPDUSTER_CHROMIUM")
    found = (
        (given,)
        if given
        else (shutil.which("chromium"), shutil.which("chromium-browser"), "/usr/bin/chromium")
    )
    for c in found:
        if c and Path(c).is_file() and os.access(c, os.X_OK):
            return c
    return None


BROWSER = find_browser()
try:
    from playwright.sync_api import sync_playwright
except ImportError:  # pragma: no cover (the test extra installs it)
    sync_playwright = None
if BROWSER is None or sync_playwright is None:
    pytest.skip(
        "live-map browser tests: no Chromium found (enable them: apt-get install chromium; "
        "playwright comes with pip install -e '.[test]')",
        allow_module_level=True,
    )


class LoopThread:
    """An asyncio loop in a daemon thread, for the server while the test drives the browser."""

    def __init__(self) -> None:
        self.loop = asyncio.new_event_loop()
        self.thread = threading.Thread(target=self.loop.run_forever, daemon=True)
        self.thread.start()

    def run(self, coro, timeout: float = 30.0):
        return asyncio.run_coroutine_threadsafe(coro, self.loop).result(timeout)

    def close(self) -> None:
        self.loop.call_soon_threadsafe(self.loop.stop)
        self.thread.join(5)


@pytest.fixture(scope="module")
def browser(tmp_path_factory):
    with sync_playwright() as p:
        ctx = p.chromium.launch_persistent_context(
            str(tmp_path_factory.mktemp("chromium-profile")),
            executable_path=BROWSER,
            headless=True,
            args=CHROMIUM_FLAGS,
            viewport={"width": 1400, "height": 760},
        )
        try:
            yield ctx
        finally:
            ctx.close()


@pytest.fixture
def loop():
    lt = LoopThread()
    yield lt
    lt.close()


SAMPLE = """() => { const m = window.cropdusterMap; return {
  t: m.t, drones: m.drones, heatSum: m.heatSum, heatVersion: m.heatVersion, frames: m.frames,
  ended: !!m.ended, rules: [...document.querySelectorAll("li.intervention")].map((li) => li.dataset.rule),
  rows: [...document.querySelectorAll("tr.drone")].map(
    (tr) => [+tr.dataset.x, +tr.dataset.y, tr.dataset.pump]) }; }"""
READY = "() => window.cropdusterMap && cropdusterMap.drones.length === 4 && cropdusterMap.heatVersion > 0"


def watch(page, until, limit_s: float) -> list[dict]:
    """Samples of the page's state every 0.25 s until ``until(sample)`` or ``limit_s``."""
    out, end = [], time.monotonic() + limit_s
    while time.monotonic() < end:
        s = page.evaluate(SAMPLE)
        out.append(s)
        if until(s):
            break
        time.sleep(0.25)
    return out


def check_against_tlogs(samples: list[dict]) -> None:
    """Every sampled marker within 1 m of its tlog position at the page's time, its pump as the
    tlog's SERVO_OUTPUT_RAW; both pump states seen; the heat map changing; an intervention."""
    pb = playback()
    pumps = set()
    checked = 0
    for s in samples:
        if s["t"] is None:
            continue
        for d, row in zip(s["drones"], s["rows"], strict=True):
            if d["x"] is None:
                continue
            want, pump = reference_at(d["sysid"], s["t"], pb)
            assert np.hypot(d["x"] - want[0], d["y"] - want[1]) < 1.0, (s["t"], d)
            assert d["pump"] == pump, (s["t"], d)
            assert row == [d["x"], d["y"], "1" if pump else "0"]  # the table says the same
            pumps.add(pump)
            checked += 1
    assert checked >= 40 and pumps == {False, True}
    assert len({round(s["heatSum"], 3) for s in samples if s["heatSum"] is not None}) >= 3
    assert any("footprint_off_field" in s["rules"] for s in samples)


def screenshot(page, path: Path) -> None:
    page.screenshot(path=str(path))
    assert path.stat().st_size > 10_000
    extra = os.environ.get("CROPDUSTER_WEB_SCREENSHOT")
    if extra:
        shutil.copyfile(path, extra)


def test_view_plays_the_run_to_its_end_in_a_browser(browser, loop, tmp_path):
    from cropduster.web.server import LiveMap

    pb = playback()  # speed 10: the 70 s run in 7 s
    lm = LiveMap(pb.field, source=pb)
    url = loop.run(lm.start())
    page = browser.new_page()
    try:
        page.goto(url)
        page.wait_for_function(READY, timeout=20_000)
        samples = watch(page, lambda s: s["ended"], 30.0)
        check_against_tlogs(samples)
        last = samples[-1]
        assert last["ended"] and last["t"] == T_END_S
        for d in last["drones"]:  # the final picture: where the tlogs leave the drones
            want, _ = reference_at(d["sysid"], T_END_S, pb)
            assert np.hypot(d["x"] - want[0], d["y"] - want[1]) < 1.0
        page.wait_for_function("() => document.getElementById('truth-figure').hidden === false")
        screenshot(page, tmp_path / "live-map-playback.png")
    finally:
        page.close()
        loop.run(lm.stop())


def test_the_slider_seeks_and_pause_holds(browser, loop):
    from cropduster.web.server import LiveMap

    pb = playback()
    lm = LiveMap(pb.field, source=pb)
    url = loop.run(lm.start())
    page = browser.new_page()
    try:
        page.goto(url)
        page.wait_for_function(READY, timeout=20_000)
        page.click("#play")  # pause
        time.sleep(0.5)
        t1 = page.evaluate("cropdusterMap.t")
        time.sleep(1.0)
        assert page.evaluate("cropdusterMap.t") == t1 and page.text_content("#play") == "play"
        page.evaluate("""() => { const s = document.getElementById('slider');
                               s.value = 35; s.dispatchEvent(new Event('input')); }""")
        page.wait_for_function("() => cropdusterMap.t === 35", timeout=10_000)
        for d in page.evaluate("cropdusterMap.drones"):
            want, pump = reference_at(d["sysid"], 35.0, pb)
            assert np.hypot(d["x"] - want[0], d["y"] - want[1]) < 1.0 and d["pump"] == pump
    finally:
        page.close()
        loop.run(lm.stop())


def test_a_live_map_fed_the_recorded_run_shows_it_as_it_flies(browser, loop, tmp_path):
    from cropduster.web.server import LiveMap

    pb = playback()
    lm = LiveMap(pb.field)
    url = loop.run(lm.start())
    clock = {"t": 0.0}

    async def planner(speed: float = 10.0, tick_wall_s: float = 0.02) -> int:
        """Publishes each state as a planner's tick would (50 Hz wall), the grids lazily."""
        t0, n = time.monotonic(), 0
        lm.publish_heat(lambda: pb.heat_at(clock["t"]))
        while clock["t"] < T_END_S:
            clock["t"] = min((time.monotonic() - t0) * speed, T_END_S)
            lm.publish(pb.state_at(clock["t"]))
            n += 1
            await asyncio.sleep(tick_wall_s)
        return n

    page = browser.new_page()
    try:
        page.goto(url)
        page.wait_for_function("() => window.cropdusterMap && cropdusterMap.mode === 'live'", timeout=20_000)
        fut = asyncio.run_coroutine_threadsafe(planner(), loop.loop)
        page.wait_for_function(READY, timeout=20_000)
        t_wall = time.monotonic()
        samples = watch(page, lambda s: s["t"] is not None and s["t"] >= T_END_S, 30.0)
        published = fut.result(30)
        wall = time.monotonic() - t_wall
        check_against_tlogs(samples)
        frames = samples[-1]["frames"] - samples[0]["frames"]
        assert published > 3 * frames and frames <= 5.0 * wall * 1.2 + 3  # ~5 Hz whatever the tick rate
        screenshot(page, tmp_path / "live-map-live.png")
    finally:
        page.close()
        loop.run(lm.stop())


def test_a_token_protected_page_refuses_without_the_token(browser, loop):
    from cropduster.web.server import LiveMap

    pb = playback()
    lm = LiveMap(pb.field, token="tk-123")
    url = loop.run(lm.start())
    page = browser.new_page()
    try:
        bare = url.split("?")[0]
        assert page.goto(bare).status == 403
        assert page.goto(bare + "?token=nope").status == 403
        assert page.goto(url).status == 200
        loop.loop.call_soon_threadsafe(lm.publish, pb.state_at(60.0))
        page.wait_for_function(
            "() => window.cropdusterMap && cropdusterMap.drones.length === 4", timeout=20_000
        )
        assert page.text_content("#name") == "demo-field"
    finally:
        page.close()
        loop.run(lm.stop())


def test_the_page_lists_the_refill_queue_and_each_drones_phase(browser, loop):
    from dataclasses import replace

    from cropduster.web.server import LiveMap
    from cropduster.web.state import QueueEntry, RefillView

    pb = playback()
    lm = LiveMap(pb.field)
    url = loop.run(lm.start())
    queue = [QueueEntry(2, 12.4), QueueEntry(0, 3.0)]
    refill = RefillView(["queued", "flying", "queued", "landed"], [0, 1, 0, 2], [[60.0, 12.0]], [3], queue)
    page = browser.new_page()
    try:
        page.goto(url)
        # the WebSocket open (the page says "live"), then a state without and one with the queue
        page.wait_for_function(
            "() => document.getElementById('status').textContent === 'live'", timeout=30_000
        )
        for state in (pb.state_at(20.0), replace(pb.state_at(20.2), refill=refill)):
            loop.run(asyncio.sleep(0.3))
            lm.publish(state)
        page.wait_for_function("() => document.querySelectorAll('#queue li').length === 2", timeout=30_000)
        got = page.evaluate(
            """() => ({ hidden: document.getElementById("refill").hidden,
              serving: document.getElementById("serving").textContent,
              queue: [...document.querySelectorAll("#queue li")].map((li) => li.textContent),
              phases: [...document.querySelectorAll("tr.drone")].map((tr) => tr.dataset.refill) })"""
        )
        assert got == {
            "hidden": False,
            "serving": "at the station: drone 4",
            "queue": ["drone 3: waiting 12 s", "drone 1: waiting 3 s"],
            "phases": ["queued", "flying", "queued", "landed"],
        }
        lm.publish(
            replace(pb.state_at(20.4), refill=RefillView(["flying"] * 4, [0, 1, 1, 2], [[60.0, 12.0]]))
        )
        page.wait_for_function("() => document.getElementById('refill').hidden", timeout=30_000)
    finally:
        page.close()
        loop.run(lm.stop())
