"""N emulated vehicles serving MAVLink 2 over TCP on one asyncio loop, on a simulated clock.

Library use (tests, benches)::

    emu = Emulator(EmulatorConfig(vehicles=2, base_port=0, speedup=50))
    await emu.start()          # emu.addresses -> [("127.0.0.1", port), ...] (ephemeral ports)
    ...
    await emu.stop()

or, for blocking clients such as pymavlink, ``with EmulatorThread(cfg) as emu:`` runs the same
emulator on a background thread's event loop.
"""

from __future__ import annotations

import asyncio
import math
import random
import threading
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

from cropduster.geo import GeoOrigin
from cropduster.link.codec import FrameParser, SigningConfig, new_mavlink, setup_signing
from cropduster_sim import framing
from cropduster_sim.channel import Channel
from cropduster_sim.clock import SimClock
from cropduster_sim.physics import PHYSICS_DT
from cropduster_sim.vehicle import Vehicle, VehicleConfig

DEFAULT_HOME = GeoOrigin(-35.363262, 149.165237, 584.0)  # ArduPilot SITL's default home
RADIO_STATUS_ID = 109
MAX_WRITE_BUFFER = 1 << 20
MAX_ERRORS = 100  # exception texts kept (all are counted)
STALE_PARTIAL_S = 0.25  # wall seconds a partial frame may wait for its remaining bytes
RX_SLICE = 4096  # bytes parsed per loop callback and client (about 1 ms of garbage at worst)


@dataclass(frozen=True)
class EmulatorConfig:
    """Everything the CLI can set. ``base_port=0`` picks ephemeral ports (one per vehicle)."""

    vehicles: int = 1
    home: GeoOrigin = DEFAULT_HOME
    speedup: float = 1.0
    host: str = "127.0.0.1"
    base_port: int = 5760
    signing_key: bytes | None = None
    drop: float = 0.0
    latency_ms: float = 0.0
    autopilot: str = "ardupilot"
    boot_s: float = 41.0  # ArduCopter 4.7 SITL: EKF usable ~41 s after the first client
    params: tuple[tuple[str, float], ...] = ()  # (NAME, value) applied at boot (--params)
    tick_s: float | None = None  # wall seconds between ticks; None: one physics step per tick
    spacing_m: float = 5.0  # vehicles without a mission start this far apart (east)
    starts_ne_m: tuple[tuple[float, float], ...] = ()  # per-vehicle start offsets (N, E) from home
    log_dir: Path | None = None
    seed: int = 0
    second_port: bool = True  # with a fixed base port, also serve base + 10 i + 2 (as SITL)
    allow_remote: bool = False  # serve on a non-loopback address only when asked explicitly

    def __post_init__(self) -> None:
        if not (isinstance(self.vehicles, int) and 1 <= self.vehicles <= 250):
            raise ValueError(f"vehicles = {self.vehicles!r}: must be an integer in 1..250")
        if not (math.isfinite(self.speedup) and self.speedup > 0):
            raise ValueError(f"speedup = {self.speedup!r}: must be > 0")
        if not (0 <= self.base_port <= 65535 - 10 * self.vehicles):
            raise ValueError(f"base_port = {self.base_port!r}: leaves no room for "
                             f"{self.vehicles} vehicles")
        if not 0.0 <= self.drop < 1.0:
            raise ValueError(f"drop = {self.drop!r}: must be a probability in [0, 1)")
        if not (math.isfinite(self.latency_ms) and self.latency_ms >= 0):
            raise ValueError(f"latency_ms = {self.latency_ms!r}: must be >= 0")
        if self.autopilot not in ("ardupilot", "px4"):
            raise ValueError(f"autopilot = {self.autopilot!r}: must be 'ardupilot' or 'px4'")
        if self.signing_key is not None and len(self.signing_key) != 32:
            raise ValueError("signing_key: must be 32 bytes")
        check_loopback(self.host, self.allow_remote, "host")
        if self.starts_ne_m and len(self.starts_ne_m) != self.vehicles:
            raise ValueError(f"starts_ne_m: {len(self.starts_ne_m)} offsets for "
                             f"{self.vehicles} vehicles")


def check_loopback(host: str, allow_remote: bool, name: str) -> str:
    """Resolve ``host`` once to a numeric IPv4 address; refuse one that is not loopback unless
    ``allow_remote`` (traffic must not leave the machine by accident)."""
    import ipaddress
    import socket

    try:
        addr = socket.getaddrinfo(host, None, socket.AF_INET, socket.SOCK_STREAM)[0][4][0]
    except (OSError, UnicodeError) as exc:
        raise ValueError(f"{name} = {host!r}: cannot resolve ({exc})") from None
    if not allow_remote and not ipaddress.ip_address(addr).is_loopback:
        raise ValueError(f"{name} = {host!r}: not a loopback address ({addr}); pass "
                         "--allow-remote to serve or send beyond this machine")
    return addr


class TcpChannel(Channel, asyncio.Protocol):
    """One TCP client of one vehicle: its own MAVLink encoder/parser, streams and signing."""

    def __init__(self, emu: Emulator, vehicle: Vehicle) -> None:
        Channel.__init__(self)
        self.emu = emu
        self.vehicle = vehicle
        self.mav = new_mavlink(vehicle.sysid, 1, file=self)
        if emu.cfg.signing_key is not None:
            setup_signing(self.mav, SigningConfig(emu.cfg.signing_key,
                                                  allow_unsigned_ids=frozenset({RADIO_STATUS_ID})))
            # one replay table per vehicle across its clients (as ArduPilot shares it), so a frame
            # captured on one connection cannot be replayed on another
            self.mav.signing.stream_timestamps = emu.signing_streams.setdefault(vehicle.sysid, {})
        self.parser = FrameParser(framing.Decoder(self.mav))  # the hot frames at C speed
        self._encoder = framing.Encoder(self.mav)
        self.transport: asyncio.Transport | None = None
        self.closed = False
        self.counters: Counter = Counter()
        self._rx_count = 0
        self._stale_armed = False
        self._rx = bytearray()  # received, not yet parsed (see data_received)
        self._tx = bytearray()  # frames packed since the last flush (one socket write each)
        self._draining = False
        self._paused = False
        self.tlog = None

    # asyncio.Protocol
    def connection_made(self, transport: asyncio.BaseTransport) -> None:
        self.transport = transport  # type: ignore[assignment]
        if self.emu.log is not None:
            self.tlog = self.emu.log.open_tlog(self.vehicle)
        self.scheduler.request(0, 1.0, self.vehicle.t)  # HEARTBEAT at 1 Hz to every client
        self.vehicle.attach(self)
        self.emu.channels.append(self)

    def connection_lost(self, exc: Exception | None) -> None:
        self.closed = True
        self.emu.retire(self)
        if self.tlog is not None:
            self.tlog.close()
            self.tlog = None
        self.vehicle.detach(self)
        if self in self.emu.channels:
            self.emu.channels.remove(self)

    def data_received(self, data: bytes) -> None:
        """Queue what arrived and parse it RX_SLICE bytes per loop callback: a client flooding
        the socket pauses its own reading, and never holds the shared loop for long."""
        self._rx += data
        if not self._draining:
            self._drain()

    def _drain(self) -> None:
        self._draining = False
        if self.closed:
            return
        chunk = bytes(self._rx[:RX_SLICE])
        del self._rx[:RX_SLICE]
        tr = self.transport
        if self._rx:  # more to parse: come back after the other callbacks, read nothing more
            self._draining = True
            self.emu.loop.call_soon(self._drain)
            if tr is not None and not self._paused:
                self._paused = True
                tr.pause_reading()
        elif self._paused and tr is not None and not tr.is_closing():
            self._paused = False
            tr.resume_reading()
        self._parse(chunk)

    def _parse(self, data: bytes) -> None:
        try:
            msgs = self.parser.feed(data)
        except Exception:  # the parser never raises by design; belt and braces
            self.counters["parser_exception"] += 1
            return
        emu = self.emu
        self._rx_count += 1
        if self.parser.pending and not self._stale_armed:
            self._stale_armed = True
            emu.loop.call_later(STALE_PARTIAL_S, self._check_stale, self._rx_count)
        if emu.latency_s > 0:
            for m in msgs:
                emu.loop.call_later(emu.latency_s, self._deliver, m)
            return
        for m in msgs:
            self._deliver(m)
        self.flush()  # the replies (ACKs, values) in one write

    def _check_stale(self, rx_count: int) -> None:
        """A partial frame with no new bytes for STALE_PARTIAL_S: drop its marker, rescan."""
        self._stale_armed = False
        if self.closed:
            return
        if rx_count == self._rx_count and self.parser.pending:
            for m in self.parser.resync():
                self._deliver(m)
            self.flush()
        if self.parser.pending:
            self._stale_armed = True
            self.emu.loop.call_later(STALE_PARTIAL_S, self._check_stale, self._rx_count)

    def _deliver(self, msg: object) -> None:
        if self.closed:
            return
        if self.tlog is not None:
            self.tlog(msg.get_msgbuf())
        if self.emu.cfg.drop and self.emu.rng.random() < self.emu.cfg.drop:
            self.counters["dropped_in"] += 1
            return
        v = self.vehicle
        try:
            v.handle(msg, self)  # at the vehicle's time of the last tick (< one tick old)
        except Exception as exc:  # a handler bug must not kill the connection; count it
            self.counters["handler_error:" + type(exc).__name__] += 1
            self.emu.record_error("handler", exc)

    # Channel
    def send(self, msg: object) -> None:
        if self.closed or msg is None:
            return
        self._encoder.send(msg)

    def write(self, buf: bytes) -> None:
        """Called by the MAVLink encoder with one packed frame: queued for ``flush`` (the end of
        the tick or of a batch of received messages), so a tick costs one socket write per client."""
        tr = self.transport
        if tr is None or tr.is_closing():
            return
        emu = self.emu
        if emu.cfg.drop and emu.rng.random() < emu.cfg.drop:
            self.counters["dropped_out"] += 1
            return
        if tr.get_write_buffer_size() + len(self._tx) > MAX_WRITE_BUFFER:
            self.counters["overflow"] += 1  # a client that does not read: drop, do not grow
            return
        if self.tlog is not None:
            self.tlog(buf)
        if emu.latency_s > 0:
            emu.loop.call_later(emu.latency_s, self._write_now, bytes(buf))
        else:
            self._tx += buf

    def flush(self) -> None:
        """Write the queued frames (one syscall for all of them)."""
        if self._tx:
            tr = self.transport
            if tr is not None and not tr.is_closing():
                tr.write(bytes(self._tx))
            self._tx.clear()

    def _write_now(self, buf: bytes) -> None:
        tr = self.transport
        if tr is not None and not tr.is_closing():
            tr.write(buf)


@dataclass
class _Server:
    vehicle: Vehicle
    server: asyncio.base_events.Server
    port: int


@dataclass
class Emulator:
    """The emulator: vehicles, one TCP server each, a tick task, optional world and log."""

    cfg: EmulatorConfig
    world_factory: Callable[[Emulator], object] | None = None
    vehicles: list[Vehicle] = field(default_factory=list)
    channels: list[TcpChannel] = field(default_factory=list)
    errors: list[str] = field(default_factory=list)

    def __post_init__(self) -> None:
        self.clock = SimClock(self.cfg.speedup)
        self.rng = random.Random(self.cfg.seed)
        # --latency-ms is simulated time like every other timer: wall delay = L / speedup
        self.latency_s = self.cfg.latency_ms / 1000.0 / self.cfg.speedup
        self.signing_streams: dict[int, dict] = {}
        self._servers: list[_Server] = []
        self._extra: list[_Server] = []
        self._task: asyncio.Task | None = None
        self.world = None
        self.ticks = 0
        self.log = None
        self.error_counts: Counter = Counter()
        self.retired: Counter = Counter()  # counters of clients that have disconnected
        self.failed = asyncio.Event()  # set when the tick task died (see _task_done)

    def _make_vehicle(self, i: int) -> Vehicle:
        h = self.cfg.home
        if self.cfg.starts_ne_m:
            n, e = self.cfg.starts_ne_m[i]
        else:
            n, e = 0.0, i * self.cfg.spacing_m
        lat, lon, alt = h.to_geodetic(e, n, 0.0)
        home = GeoOrigin(lat, lon, h.alt_m)
        vc = VehicleConfig(system_id=i + 1, home=home, boot_s=self.cfg.boot_s,
                           params=self.cfg.params)
        if self.cfg.autopilot == "px4":
            from cropduster_sim.px4 import Px4Vehicle

            return Px4Vehicle(vc)
        return Vehicle(vc)

    @property
    def addresses(self) -> list[tuple[str, int]]:
        return [(self.cfg.host, s.port) for s in self._servers]

    async def start(self) -> None:
        """Create the vehicles and the world, open the servers, then start the clock and tick."""
        self.loop = asyncio.get_running_loop()
        self.clock = SimClock(self.cfg.speedup)
        self.vehicles = [self._make_vehicle(i) for i in range(self.cfg.vehicles)]
        try:
            if self.cfg.log_dir is not None:
                from cropduster_sim.log import RunLog

                self.log = RunLog(Path(self.cfg.log_dir), self)
            if self.world_factory is not None:
                self.world = self.world_factory(self)
            await self._open_servers()
        except BaseException:
            await self._close()  # a failed start leaks no listening socket or log file
            raise
        # simulated time 0 is now, not before the (possibly slow) world set-up
        self.clock = SimClock(self.cfg.speedup)
        for v in self.vehicles:
            v.t = v.t_boot = v.ground_since = 0.0
        self._task = asyncio.create_task(self._run())
        self._task.add_done_callback(self._task_done)

    async def _open_servers(self) -> None:
        for i, v in enumerate(self.vehicles):
            port = 0 if self.cfg.base_port == 0 else self.cfg.base_port + 10 * i
            server = await self.loop.create_server(lambda v=v: TcpChannel(self, v),
                                                   self.cfg.host, port, reuse_address=True)
            real = server.sockets[0].getsockname()[1]
            self._servers.append(_Server(v, server, real))
            if self.cfg.base_port != 0 and self.cfg.second_port:
                # like SITL's SERIAL1: a second TCP port, base + 10 i + 2, same vehicle
                extra = await self.loop.create_server(lambda v=v: TcpChannel(self, v),
                                                      self.cfg.host, real + 2,
                                                      reuse_address=True)
                self._extra.append(_Server(v, extra, real + 2))

    def tick_wall_s(self) -> float:
        """Wall seconds between ticks: about one 0.05 s physics step, within 1..20 ms."""
        if self.cfg.tick_s is not None:
            return self.cfg.tick_s
        return min(0.02, max(0.001, PHYSICS_DT / self.cfg.speedup))

    async def _run(self) -> None:
        tick = self.tick_wall_s()
        loop = asyncio.get_running_loop()
        due = loop.time()
        while True:
            self.step()
            due += tick  # absolute deadlines: the period stays `tick` while work fits in it
            now = loop.time()
            if due < now - 5 * tick:
                due = now  # overloaded: do not try to catch up a long stall
            await asyncio.sleep(max(0.0, due - now))

    def record_error(self, where: str, exc: BaseException) -> None:
        """Count an exception caught in a tick stage or a handler; keep the first MAX_ERRORS."""
        self.error_counts[where] += 1
        if len(self.errors) < MAX_ERRORS:
            self.errors.append(f"{where}: {exc!r}")

    def step(self) -> None:
        """One tick: every vehicle to the current simulated time, the world, then streams.
        Each stage is guarded: an exception is recorded and the emulator keeps running."""
        t = self.clock.now()
        self.ticks += 1
        for v in self.vehicles:
            try:
                v.update(t)
            except Exception as exc:  # never let one vehicle stop the rest
                self.record_error("vehicle", exc)
        if self.world is not None:
            try:
                self.world.update(t)
            except Exception as exc:
                self.record_error("world", exc)
        for ch in list(self.channels):
            if not ch.closed:
                try:
                    ch.vehicle.emit(ch)
                    ch.transfers.poll(t, max(1.0, 0.3 * self.cfg.speedup), ch.send)
                except Exception as exc:
                    self.record_error("telemetry", exc)
                try:
                    ch.flush()  # everything this tick sent the client, broadcasts too
                except Exception as exc:
                    self.record_error("flush", exc)
        if self.log is not None:
            try:
                self.log.update(t)
            except Exception as exc:
                self.record_error("log", exc)

    def _task_done(self, task: asyncio.Task) -> None:
        """The tick task ended by itself (a bug past the stage guards): record it and set
        ``failed`` so the CLI shuts down cleanly instead of serving a frozen vehicle."""
        if task.cancelled():
            return
        exc = task.exception()
        if exc is not None:
            self.record_error("tick", exc)
        self.failed.set()

    async def stop(self) -> None:
        """Close the servers and clients, flush the log (always, whatever the tick task did)."""
        try:
            if self._task is not None:
                self._task.cancel()
                try:
                    await self._task
                except asyncio.CancelledError:
                    pass
                except Exception as exc:  # already recorded by _task_done
                    if not self.errors:
                        self.record_error("tick", exc)
                self._task = None
        finally:
            await self._close()

    async def _close(self) -> None:
        for s in self._servers + self._extra:
            s.server.close()
        for ch in list(self.channels):
            if ch.transport is not None:
                ch.transport.close()
        for s in self._servers + self._extra:
            try:
                await asyncio.wait_for(s.server.wait_closed(), 2.0)
            except Exception:  # noqa: PERF203 - shutdown path (includes the timeout)
                pass
        for ch in list(self.channels):  # clients that did not go away in the grace period
            if ch.transport is not None and not ch.transport.is_closing():
                ch.transport.abort()
        try:
            if self.world is not None and hasattr(self.world, "close"):
                self.world.close()
        finally:
            if self.log is not None:
                self.log.close()
                self.log = None

    def retire(self, ch: TcpChannel) -> None:
        """Fold a disconnecting client's counters into the emulator's totals (kept for stats)."""
        self.retired.update(_channel_counts(ch))

    def stats(self) -> dict[str, int]:
        """Totals of what was dropped or ignored, over vehicles and all clients (past too)."""
        out: Counter = Counter(self.retired)
        for v in self.vehicles:
            out.update({"ignored:" + k: n for k, n in v.stats.ignored.items()})
            out.update({"error:" + k: n for k, n in v.stats.errors.items()})
        for ch in self.channels:
            out.update(_channel_counts(ch))
        for k, n in self.error_counts.items():
            out["error:" + k] += n
        w = self.world
        if w is not None and hasattr(w, "stats"):
            out["world:steps"] = w.stats.steps
            out["world:readings"] = w.stats.readings
            out["world:max_lag_ms_sim"] = int(1000 * w.stats.max_lag_s)
        return dict(out)


class EmulatorThread:
    """Run an Emulator on a background thread's event loop (for blocking clients)."""

    def __init__(self, cfg: EmulatorConfig,
                 world_factory: Callable[[Emulator], object] | None = None) -> None:
        self.cfg = cfg
        self.emu = Emulator(cfg, world_factory)
        self._loop = asyncio.new_event_loop()
        self._ready = threading.Event()
        self._thread = threading.Thread(target=self._main, name="emulator", daemon=True)
        self._exc: BaseException | None = None

    def _main(self) -> None:
        asyncio.set_event_loop(self._loop)
        try:
            self._loop.run_until_complete(self.emu.start())
        except BaseException as exc:  # report start failures to the caller
            self._exc = exc
            self._ready.set()
            self._loop.close()
            return
        self._ready.set()
        self._loop.run_forever()
        self._loop.run_until_complete(self.emu.stop())
        self._loop.close()

    def start(self) -> Emulator:
        self._thread.start()
        self._ready.wait(10)
        if self._exc is not None:
            raise self._exc
        return self.emu

    def call(self, fn: Callable[[], object]) -> object:
        """Run ``fn`` on the emulator's loop thread and return its result."""
        fut = asyncio.run_coroutine_threadsafe(_call(fn), self._loop)
        return fut.result(10)

    def stop(self) -> None:
        if self._thread.is_alive():
            self._loop.call_soon_threadsafe(self._loop.stop)
            self._thread.join(10)

    def __enter__(self) -> EmulatorThread:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()

    @property
    def addresses(self) -> list[tuple[str, int]]:
        return self.emu.addresses

    @property
    def vehicles(self) -> list[Vehicle]:
        return self.emu.vehicles


def _channel_counts(ch: TcpChannel) -> Counter:
    out: Counter = Counter({"parse:" + k: n for k, n in ch.parser.stats.bad.items()})
    out.update(ch.counters)
    sg = ch.mav.signing
    if sg.secret_key is not None:
        out["signing:badsig"] += sg.badsig_count
        out["signing:reject_unsigned"] += sg.reject_count
    return out


async def _call(fn: Callable[[], object]) -> object:
    return fn()
