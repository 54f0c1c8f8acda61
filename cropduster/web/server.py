"""``LiveMap``: one page, its script and a WebSocket, served by aiohttp from the caller's loop.

The planner calls ``publish`` at each tick: it stores the latest state and wakes the senders,
nothing more (no encoding, no I/O), so the tick never waits on a browser. Each browser has its
own sender task that sends the newest state at most ``state_hz`` times a second, and its slow,
heavy parts (SLOW_KEYS: readings, cells, interventions) with the grids at most ``heat_hz``
times; a state published meanwhile replaces the one not yet sent (latest wins), and each
message is encoded once for all browsers, in the sender that first needs it. A browser that
stops reading blocks only its own sender (aiohttp waits for the socket to drain past 64 KiB)
and is dropped after ``send_timeout_s``: memory stays flat whatever the browsers do.

Read-only: whatever a page sends on the WebSocket is discarded. Binds 127.0.0.1 unless told
otherwise (a warning is logged for any other address); with ``token`` every request needs
``?token=`` (403 otherwise). A ``source`` (cropduster.web.playback) adds the playback routes
``/api/frame?t=`` that the page polls in playback mode.
"""

from __future__ import annotations

import asyncio
import contextlib
import hmac
import html
import logging
import math
import time
import urllib.parse
from collections.abc import Awaitable, Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol

from aiohttp import WSMsgType, web

from cropduster.web.state import FieldView, HeatLayers, MapState, fields_of, to_json

__all__ = ["LiveMap", "FrameSource", "LOOPBACK", "STATIC", "parse_web_address"]

log = logging.getLogger(__name__)
Handler = Callable[[web.Request], Awaitable[web.StreamResponse]]
STATIC = Path(__file__).resolve().parent / "static"
LOOPBACK = ("127.0.0.1", "localhost", "::1")
# The state's parts that change slowly (a sensor period, a goal update) and weigh most: sent
# with the grids, about once a second, not with every state.
SLOW_KEYS = ("readings", "cells", "interventions", "estimate")
_FILES = {
    "/": ("index.html", "text/html"),
    "/map.js": ("map.js", "text/javascript"),
    "/map.css": ("map.css", "text/css"),
}


class FrameSource(Protocol):
    """What the playback routes read: the run's meta data and its state at a mission time."""

    def meta(self) -> dict[str, Any]: ...

    def frame(self, t_s: float, heat: bool) -> dict[str, Any]: ...


@dataclass
class _Latest:
    """A value published by the planner, its version, and its JSON once encoded."""

    value: Any = None
    version: int = 0
    text: str | None = None
    text_version: int = -1
    plain: Any = None
    plain_version: int = -1
    slow: str | None = None
    slow_version: int = -1


class LiveMap:
    """The live map server. ``await start()`` (returns the URL), ``publish(state)`` each tick,
    ``publish_heat(layers)`` whenever convenient, ``await stop()`` at the end."""

    def __init__(
        self,
        field: FieldView,
        host: str = "127.0.0.1",
        port: int = 0,
        *,
        token: str | None = None,
        state_hz: float = 5.0,
        heat_hz: float = 1.0,
        send_timeout_s: float = 5.0,
        source: FrameSource | None = None,
    ) -> None:
        self.field = field
        self.host, self.port = host, int(port)
        self.token = token or None
        self.state_period_s = 1.0 / float(state_hz)
        self.heat_period_s = 1.0 / float(heat_hz)
        self.send_timeout_s = float(send_timeout_s)
        self.source = source
        self._state = _Latest()
        self._heat = _Latest()
        self._heat_made = -math.inf  # monotonic time the heat callable last ran
        self._field_text = to_json("field", field)
        self._wake: dict[int, asyncio.Event] = {}
        self._sockets: set[web.WebSocketResponse] = set()
        self._senders: dict[int, asyncio.Task[None]] = {}
        self._transports: dict[web.WebSocketResponse, asyncio.Transport] = {}
        self._runner: web.AppRunner | None = None
        self.dropped = 0  # browsers dropped for not reading
        self.sent = 0  # messages sent to all browsers

    # ---- the planner's side -----------------------------------------------------------------
    def publish(self, state: MapState | dict[str, Any]) -> None:
        """The latest state (a MapState or a dict of its fields): stored, senders woken. O(1)
        in the state's size and O(browsers) in wake-ups; never blocks, never encodes. The
        object is the map's from now on: publish a new one each tick, do not change it."""
        self._state.value = state
        self._state.version += 1
        for ev in self._wake.values():
            ev.set()

    def publish_heat(self, layers: HeatLayers | Callable[[], HeatLayers]) -> None:
        """The latest grids, or a callable making them: a callable runs at most ``heat_hz``
        times a second, in a sender, and only while a browser watches."""
        self._heat.value = layers
        self._heat.version += 1
        for ev in self._wake.values():
            ev.set()

    @property
    def clients(self) -> int:
        return len(self._wake)

    @property
    def url(self) -> str:
        host = f"[{self.host}]" if ":" in self.host else self.host
        q = f"?token={urllib.parse.quote(self.token, safe='')}" if self.token else ""
        return f"http://{host}:{self.port}/{q}"

    # ---- serving ------------------------------------------------------------------------------
    def app(self) -> web.Application:
        app = web.Application(middlewares=[self._guard])
        for path in _FILES:
            app.router.add_get(path, self._static)
        app.router.add_get("/favicon.ico", self._no_icon)
        app.router.add_get("/ws", self._ws)
        app.router.add_get("/api/run", self._run_meta)
        app.router.add_get("/api/frame", self._frame)
        return app

    async def start(self) -> str:
        """Serve on the running loop; the URL to open (with the token when one is set)."""
        if self.host not in LOOPBACK:
            log.warning(
                "live map bound to %s: anyone who can reach this address sees the run%s",
                self.host,
                "" if self.token else " (no --web-token set)",
            )
        self._runner = web.AppRunner(self.app(), access_log=None, handle_signals=False, shutdown_timeout=1.0)
        await self._runner.setup()
        site = web.TCPSite(self._runner, self.host, self.port)
        await site.start()
        if self.port == 0:
            self.port = int(self._runner.addresses[0][1])
        return self.url

    async def stop(self) -> None:
        """Send every browser the last state and grids published (the run's end, which its
        sender may not have reached at its pace), close its WebSocket (1.5 s at most in all: a
        browser that does not read is cut), then the server: the planner's own stop is never
        held up by a page."""
        if self._runner is None:
            return
        senders = list(self._senders.values())
        for task in senders:
            task.cancel()
        if senders:  # a send to a browser that stopped reading may not end when cancelled
            await asyncio.wait(senders, timeout=0.5)
        socks = list(self._sockets)
        if socks:
            await asyncio.wait([asyncio.ensure_future(self._close(ws)) for ws in socks], timeout=1.5)
        for ws in list(self._sockets):  # still open: cut, so no handler holds up the cleanup
            transport = self._transports.get(ws)
            if transport is not None:
                transport.abort()
        await self._runner.cleanup()
        self._runner = None

    async def _close(self, ws: web.WebSocketResponse) -> None:
        """The last state, its slow part and the grids to one browser, then the close."""
        with contextlib.suppress(Exception):
            for text in (self._state_text(), self._slow_text(), self._heat_text()):
                if text is not None:
                    await asyncio.wait_for(ws.send_str(text), 0.25)
        with contextlib.suppress(Exception):
            await asyncio.wait_for(ws.close(code=1001, message=b"live map stopped"), 1.0)

    @web.middleware
    async def _guard(self, request: web.Request, handler: Handler) -> web.StreamResponse:
        if request.method != "GET":
            raise web.HTTPMethodNotAllowed(request.method, ["GET"])
        if self.token is not None:
            given = request.query.get("token", "")
            if not hmac.compare_digest(given.encode(), self.token.encode()):
                raise web.HTTPForbidden(text="live map: a valid ?token= is required\n")
        response: web.StreamResponse = await handler(request)
        return response

    async def _static(self, request: web.Request) -> web.Response:
        name, ctype = _FILES[request.path]
        body = (STATIC / name).read_bytes()
        if name == "index.html" and self.token is not None:  # the page's own files need it too
            q = html.escape("?token=" + urllib.parse.quote(self.token, safe="")).encode()
            body = body.replace(b'href="map.css"', b'href="map.css' + q + b'"')
            body = body.replace(b'src="map.js"', b'src="map.js' + q + b'"')
        return web.Response(body=body, content_type=ctype, headers={"Cache-Control": "no-store"})

    async def _no_icon(self, request: web.Request) -> web.Response:
        return web.Response(status=204)

    async def _run_meta(self, request: web.Request) -> web.Response:
        meta = {"mode": "live"} if self.source is None else {"mode": "playback", **self.source.meta()}
        return web.Response(text=to_json("run", meta), content_type="application/json")

    async def _frame(self, request: web.Request) -> web.Response:
        if self.source is None:
            raise web.HTTPNotFound(text="live map: no playback here\n")
        try:
            t = float(request.query.get("t", "0"))
        except ValueError:
            raise web.HTTPBadRequest(text="live map: t must be a number\n") from None
        if not math.isfinite(t):
            raise web.HTTPBadRequest(text="live map: t must be finite\n")
        data = self.source.frame(t, heat=request.query.get("heat") == "1")
        return web.Response(text=to_json("frame", data), content_type="application/json")

    async def _ws(self, request: web.Request) -> web.WebSocketResponse:
        # no permessage-deflate: on loopback or a LAN the bytes are cheap, the planner's CPU is not
        ws = web.WebSocketResponse(heartbeat=10.0, max_msg_size=4096, compress=False)
        await ws.prepare(request)
        key = id(ws)
        self._sockets.add(ws)
        if request.transport is not None:
            self._transports[ws] = request.transport
        self._wake[key] = wake = asyncio.Event()
        wake.set()
        sender = asyncio.get_running_loop().create_task(self._sender(ws, request, wake))
        self._senders[key] = sender
        try:
            async for msg in ws:  # read-only: anything the page sends is discarded
                if msg.type == WSMsgType.ERROR:
                    break
        finally:
            self._wake.pop(key, None)
            self._senders.pop(key, None)
            self._sockets.discard(ws)
            self._transports.pop(ws, None)
            sender.cancel()
            with contextlib.suppress(asyncio.CancelledError, Exception):
                await sender
        return ws

    # ---- one browser's sender -------------------------------------------------------------------
    def _plain_state(self) -> dict[str, Any] | None:
        """The latest state's top-level fields, once per version."""
        s = self._state
        if s.value is None:
            return None
        if s.plain_version != s.version:
            s.plain, s.plain_version = fields_of(s.value), s.version
        plain_fields: dict[str, Any] = s.plain
        return plain_fields

    def _state_text(self) -> str | None:
        """The state's fast part (everything but SLOW_KEYS), encoded once per version."""
        s, p = self._state, self._plain_state()
        if p is None:
            return None
        if s.text_version != s.version:
            s.text = to_json("state", {k: v for k, v in p.items() if k not in SLOW_KEYS})
            s.text_version = s.version
        return s.text

    def _slow_text(self) -> str | None:
        """The state's slow part (SLOW_KEYS), encoded once per version it is asked for."""
        s, p = self._state, self._plain_state()
        if p is None:
            return None
        if s.slow_version != s.version:
            s.slow = to_json("state", {k: p[k] for k in SLOW_KEYS if k in p})
            s.slow_version = s.version
        return s.slow

    def _heat_text(self) -> str | None:
        h = self._heat
        if h.value is None:
            return None
        now = time.monotonic()
        if callable(h.value):
            if h.text is None or now - self._heat_made >= self.heat_period_s:
                h.text, self._heat_made = to_json("heat", h.value()), now
            return h.text
        if h.text_version != h.version:
            h.text, h.text_version = to_json("heat", h.value), h.version
        return h.text

    async def _send(self, ws: web.WebSocketResponse, text: str) -> None:
        await asyncio.wait_for(ws.send_str(text), self.send_timeout_s)
        self.sent += 1

    async def _sender(self, ws: web.WebSocketResponse, request: web.Request, wake: asyncio.Event) -> None:
        sent_state = sent_slow = sent_heat = None
        heat_at = -math.inf
        try:
            await self._send(ws, self._field_text)
            while not ws.closed:
                await wake.wait()
                wake.clear()
                text = self._state_text()
                if text is not None and text is not sent_state:
                    await self._send(ws, text)
                    sent_state = text
                if time.monotonic() - heat_at >= self.heat_period_s:
                    heat_at = time.monotonic()
                    slow = self._slow_text()
                    if slow is not None and slow is not sent_slow:
                        await self._send(ws, slow)
                        sent_slow = slow
                    heat = self._heat_text()
                    if heat is not None and heat is not sent_heat:
                        await self._send(ws, heat)
                        sent_heat = heat
                await asyncio.sleep(self.state_period_s)
        except TimeoutError:
            self.dropped += 1
            log.info("live map: a browser that stopped reading was dropped")
            if request.transport is not None:
                request.transport.abort()
        except (ConnectionError, RuntimeError):  # the browser went away
            return


def parse_web_address(text: str) -> tuple[str, int]:
    """``HOST:PORT``, ``[IPv6]:PORT`` or a bare ``PORT`` (on 127.0.0.1) -> (host, port); a
    ValueError names what is wrong."""
    s = text.strip()
    host, sep, port = s.rpartition(":") if ":" in s else ("", "", s)
    host = host[1:-1] if host.startswith("[") and host.endswith("]") else host
    if not port.isdigit() or not 0 <= int(port) <= 65535:
        raise ValueError(f"--web = {text!r}: give HOST:PORT (a port 0..65535)")
    if sep and not host:
        raise ValueError(f"--web = {text!r}: give HOST:PORT (the host is empty)")
    return host or "127.0.0.1", int(port)
