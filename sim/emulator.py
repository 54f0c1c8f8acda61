"""N emulated vehicles serving MAVLink 2 over TCP on one asyncio loop, on a simulated clock.

Library use (tests, benches)::

    emu = Emulator(EmulatorConfig(vehicles=2, base_port=0, speedup=50))
    await emu.start()          # emu.addresses -> [("127.0.0.1", port), ...] (ephemeral ports)
    ...
    await emu.stop()

or, for blocking clients such as pymavlink, ``with EmulatorThread(cfg) as emu:`` runs the same
emulator on a background thread's event loop. Each client is a sim/tcp.py TcpChannel; the
configuration is sim/config.py's (re-exported here).
"""

from __future__ import annotations

import asyncio
import functools
import random
import tempfile
import threading
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Protocol

from cropduster.geo import GeoOrigin
from cropduster_sim.clock import SimClock
from cropduster_sim.config import DEFAULT_HOME, EmulatorConfig, check_loopback
from cropduster_sim.physics import PHYSICS_DT
from cropduster_sim.tcp import TcpChannel, channel_counts
from cropduster_sim.vehicle import Vehicle, VehicleConfig

if TYPE_CHECKING:
    from cropduster_sim.log import RunLog

__all__ = ["DEFAULT_HOME", "Emulator", "EmulatorConfig", "EmulatorThread", "check_loopback"]
MAX_ERRORS = 100  # exception texts kept (all are counted)


class WorldModel(Protocol):
    """What each tick calls on the optional world (sim/world.py's World, or a test's)."""

    def update(self, t: float) -> None: ...


@dataclass
class _Server:
    vehicle: Vehicle
    server: asyncio.base_events.Server
    port: int


@dataclass
class Emulator:
    """The emulator: vehicles, one TCP server each, a tick task, optional world and log."""

    cfg: EmulatorConfig
    world_factory: Callable[[Emulator], WorldModel] | None = None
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
        self.world: WorldModel | None = None
        self.ticks = 0
        self.log: RunLog | None = None
        self.error_counts: Counter = Counter()
        self.retired: Counter = Counter()  # counters of clients that have disconnected
        self.failed = asyncio.Event()  # set when the tick task died (see _task_done)
        self._tmp: tempfile.TemporaryDirectory | None = None

    def workdir(self, i: int) -> Path | None:
        """Vehicle ``i``'s (0-based) working folder, as SITL's current directory (its
        scripts/ and FTP root); None for PX4."""
        if self.cfg.autopilot != "ardupilot":
            return None
        base = self.cfg.workdir
        if base is None:
            if self._tmp is None:
                self._tmp = tempfile.TemporaryDirectory(prefix="cropduster-sim-")
            base = Path(self._tmp.name)
        return Path(base) / f"vehicle-{i + 1}"

    def _make_vehicle(self, i: int) -> Vehicle:
        h = self.cfg.home
        if self.cfg.starts_ne_m:
            n, e = self.cfg.starts_ne_m[i]
        else:
            n, e = 0.0, i * self.cfg.spacing_m
        lat, lon, alt = h.to_geodetic(e, n, 0.0)
        home = GeoOrigin(lat, lon, h.alt_m)
        vc = VehicleConfig(
            system_id=i + 1,
            home=home,
            boot_s=self.cfg.boot_s,
            params=self.cfg.params,
            workdir=self.workdir(i),
            scripting=self.cfg.scripting,
        )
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
            server = await self.loop.create_server(
                functools.partial(TcpChannel, self, v), self.cfg.host, port, reuse_address=True
            )
            real = server.sockets[0].getsockname()[1]
            self._servers.append(_Server(v, server, real))
            if self.cfg.base_port != 0 and self.cfg.second_port:
                # like SITL's SERIAL1: a second TCP port, base + 10 i + 2, same vehicle
                extra = await self.loop.create_server(
                    functools.partial(TcpChannel, self, v), self.cfg.host, real + 2, reuse_address=True
                )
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

    def start_world(self, monotonic_s: float | None = None) -> float | None:
        """Start a held world's clock at the simulated time of ``monotonic_s`` (a
        ``time.monotonic()`` stamp; default now): its truth time 0 (sim/world.py). The world's
        start in emulator seconds, None without a world that can be started."""
        start = getattr(self.world, "start", None)
        if start is None:
            return None
        t = self.clock.now() if monotonic_s is None else self.clock.at(monotonic_s)
        start(t)
        return t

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
                    transfers = ch.transfers
                    if transfers is None:  # set by Vehicle.attach, before the channel is listed
                        raise RuntimeError("channel not attached to its vehicle")
                    transfers.poll(t, max(1.0, 0.3 * self.cfg.speedup), ch.send)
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
            if self._tmp is not None:
                self._tmp.cleanup()
                self._tmp = None

    def retire(self, ch: TcpChannel) -> None:
        """Fold a disconnecting client's counters into the emulator's totals (kept for stats)."""
        self.retired.update(channel_counts(ch))

    def stats(self) -> dict[str, int]:
        """Totals of what was dropped or ignored, over vehicles and all clients (past too)."""
        out: Counter = Counter(self.retired)
        for v in self.vehicles:
            out.update({"ignored:" + k: n for k, n in v.stats.ignored.items()})
            out.update({"error:" + k: n for k, n in v.stats.errors.items()})
        for ch in self.channels:
            out.update(channel_counts(ch))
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

    def __init__(
        self, cfg: EmulatorConfig, world_factory: Callable[[Emulator], WorldModel] | None = None
    ) -> None:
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


async def _call(fn: Callable[[], object]) -> object:
    return fn()
