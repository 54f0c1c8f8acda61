"""Helpers for the `cropduster world` tests: the observer service on a thread of its own, a TCP
relay whose link can be cut (and which records the positions it let through), and the spray rows
of a run directory."""

from __future__ import annotations

import asyncio
import csv
import socket
import threading
import time
from pathlib import Path

from cropduster.link.codec import FrameParser, mavlink, new_mavlink
from cropduster.observer.service import WorldConfig, WorldService


class WorldThread:
    """A WorldService on a background thread's event loop; ``stop()`` returns its summary."""

    def __init__(self, cfg: WorldConfig) -> None:
        self.svc = WorldService(cfg)
        self.summary: dict | None = None
        self.error: BaseException | None = None
        self.ready = threading.Event()
        self._loop = asyncio.new_event_loop()
        self._thread = threading.Thread(target=self._main, name="world", daemon=True)

    def _main(self) -> None:
        try:
            self.summary = self._loop.run_until_complete(self.svc.run(on_ready=lambda _w: self.ready.set()))
        except BaseException as exc:  # the test reads it
            self.error = exc
            self.ready.set()
        finally:
            self._loop.close()

    def start(self, timeout: float = 30.0) -> WorldThread:
        self._thread.start()
        assert self.ready.wait(timeout), "the world did not observe its vehicles"
        if self.error is not None:
            raise self.error
        return self

    def catch_up(self, t_s: float, timeout_s: float = 120.0) -> bool:
        """Wait (at most ``timeout_s`` wall seconds) until the world's truth has taken every
        model step due by vehicle time ``t_s``: a loaded machine's world works through its
        backlog behind the vehicles' clock. False if it did not."""
        end = time.monotonic() + timeout_s
        while time.monotonic() < end and self._thread.is_alive():
            host = self.svc.host
            if host is not None and not host.due(t_s):
                return True
            time.sleep(0.02)
        return False

    def stop(self) -> dict:
        if self._thread.is_alive():
            self._loop.call_soon_threadsafe(self.svc.stop)
        self._thread.join(60)
        if self.error is not None:
            raise self.error
        assert self.summary is not None
        return self.summary


class CutRelay:
    """A TCP relay 127.0.0.1:port -> target that forwards both ways until ``cut``: then bytes
    are read and dropped (a radio out of range), until ``restore``. ``positions`` are the
    time_boot_ms (seconds) of every GLOBAL_POSITION_INT it forwarded to its client: the
    vehicle telemetry the client was given, holes and all."""

    def __init__(self, target_port: int) -> None:
        self.target_port = target_port
        self.server = socket.create_server(("127.0.0.1", 0))
        self.port = self.server.getsockname()[1]
        self.cut = threading.Event()
        self._closing = threading.Event()
        self._socks: list[socket.socket] = [self.server]
        self.positions: list[float] = []
        self._parser = FrameParser(new_mavlink(0, 0))
        threading.Thread(target=self._accept, daemon=True).start()

    def _accept(self) -> None:
        try:
            client, _ = self.server.accept()
        except OSError:
            return
        upstream = socket.create_connection(("127.0.0.1", self.target_port))
        self._socks += [client, upstream]
        for a, b in ((client, upstream), (upstream, client)):
            threading.Thread(target=self._pump, args=(a, b, b is client), daemon=True).start()

    def _pump(self, src: socket.socket, dst: socket.socket, to_client: bool) -> None:
        while not self._closing.is_set():
            try:
                data = src.recv(65536)
            except OSError:
                return
            if not data:
                return
            if not self.cut.is_set():
                try:
                    dst.sendall(data)
                except OSError:
                    return
                if to_client:  # the same bytes through the same parser as the client's
                    for msg in self._parser.feed(data):
                        if msg.get_msgId() == mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT:
                            self.positions.append(msg.time_boot_ms / 1000.0)

    def close(self) -> None:
        self._closing.set()
        for s in self._socks:
            try:
                s.close()
            except OSError:
                pass


def spray_rows(run_dir: Path) -> list[dict]:
    """The rows of a world's sprays.csv (t_s, sysid, x_m, y_m, rate_model, removed_model)."""
    with open(run_dir / "sprays.csv", newline="") as fh:
        return [{k: float(v) for k, v in row.items()} for row in csv.DictReader(fh)]
