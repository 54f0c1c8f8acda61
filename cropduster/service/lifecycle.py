"""The planner service (`cropduster fly`): the Controller flying a team, from connection to report.

One asyncio loop holds, under one TaskGroup: a pump task per drone (cropduster.service.drone),
the pump watchdog (cropduster.service.watchdog), the watch on the vehicles' own clocks, the
sensor ingest (cropduster.sensors.ingest into cropduster.service.feed) and the controller tick
every `Controller.period_s` mission seconds (goals on the mission's goal period inside it).

Mission clock (cropduster.service.clocks): t = (monotonic - start) x `speedup`. Tick k runs at
t_k = k x period_s and everything it decides is keyed on t_k, not on the wall, so decisions.jsonl
is a function of what the tick observed. A drone the link's progress watchdog sees not moving
toward its target is treated as a lost link (out of the coverage, pump off) and logged as a
`no_progress` intervention; the vehicles' own clocks are compared with --speedup and a mismatch
stops the flight.

Stop (SIGINT/SIGTERM, also while connecting; --duration reached; a speedup mismatch): every pump
off, then RTL or LAND (`run.at_end`, default rtl) for every drone still armed, every task
awaited, logs closed, summary.json and the figures written, exit 0 (2 for the mismatch, 1 for a
pump-off not confirmed).
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import signal
from collections.abc import Awaitable, Callable, Sequence
from typing import Any, TypeVar

import numpy as np

from cropduster.choices import Autopilot, LinkLossAction, PumpMethod
from cropduster.control import Controller, Phase
from cropduster.controller_io import Commands, Observations
from cropduster.errors import ConfigError, LinkError
from cropduster.link.connect import MavsdkLog, open_detected
from cropduster.link.forward import GcsForward
from cropduster.link.transport import parse_connection
from cropduster.link.vehicle import LinkConfig, VehicleLink
from cropduster.sensors import ReadingBatch, ReadingValidator
from cropduster.sensors.ingest import ReadingQueue, open_sensors
from cropduster.service.clocks import ClockCheck, MissionClock
from cropduster.service.drone import Drone
from cropduster.service.feed import ReadingFeed
from cropduster.service.figures import gridded_frames, write_figures
from cropduster.service.guard import GuardWatch, prepare_team
from cropduster.service.label import LabelWatch
from cropduster.service.options import ServiceConfig
from cropduster.service.recorder import Recorder, estimate_summary
from cropduster.service.rundir import RunDirectory
from cropduster.service.startcheck import AtField
from cropduster.service.tick import TeamTick, relaunch
from cropduster.service.watchdog import PumpWatchdog

__all__ = ["Service", "fly"]

log = logging.getLogger(__name__)
T = TypeVar("T")
# At the stop, with --gcs-out, the links stay open until each vehicle's HEARTBEAT (1 Hz) went to
# the GCS this many more times after its RTL/LAND, at most HANDOVER_S vehicle seconds
# (cropduster.link.forward)
HANDOVER_BEATS = 3
HANDOVER_S = 5.0


async def _first(main: asyncio.Future[Any], stop: asyncio.Event) -> None:
    """Wait until `main` is done or `stop` is set (the waiter on `stop` cancelled and awaited)."""
    waiter = asyncio.ensure_future(stop.wait())
    try:
        await asyncio.wait([main, waiter], return_when=asyncio.FIRST_COMPLETED)
    finally:
        waiter.cancel()
        await asyncio.wait([waiter])


class Service:
    """The run: links, readings feed, controller tick, record (see the module doc)."""

    def __init__(
        self, cfg: ServiceConfig, *, links: Sequence[VehicleLink] = (), clock: MissionClock | None = None
    ) -> None:
        self.cfg = cfg
        m, v = cfg.mission, cfg.mission.vehicles
        self.mission = m
        self.ctrl = Controller(m, lloyd_tol=cfg.lloyd_tol)
        self.period_s = self.ctrl.period_s
        self.duration_s = float(cfg.duration_s if cfg.duration_s is not None else m.run.t_end_s)
        self.clock = clock or MissionClock(cfg.speedup)
        self.run = RunDirectory(cfg.out)
        self.feed = ReadingFeed(m, self.run, self.period_s, cfg.queue_size, clock=lambda: self.clock.now())
        self.at_field = AtField(m)
        self.ctrl.safety.for_vehicles(float(v.max_speed_m_s), self.period_s, float(m.field.time_scale_s))
        label = LabelWatch.of(self.ctrl, lambda: self.clock.now())  # the label as the pumps gave it
        self.watchdog = PumpWatchdog(self.ctrl.safety.gate, min_alt_m=float(v.min_spray_alt_m), label=label)
        self.team = TeamTick(m, self.period_s, self.watchdog, confirm=cfg.refill_confirm)
        self.recorder = Recorder(self.run)
        self.recorder.start(self.duration_s, self.period_s)
        self.area_model = float(m.field.polygon.area) / float(m.field.scale_m) ** 2
        self.links = list(links)
        self.drones: list[Drone] = []
        self.stop = asyncio.Event()
        self.t = 0.0
        self.stop_reason = ""
        self.pump_off_refused: list[int] = []  # drones whose pump-off the stop could not confirm
        self.clocks: list[ClockCheck] = []  # each vehicle's clock rate (fed by its frames)
        self.speedup_mismatch = ""  # one line naming both speedups, when the vehicles' differs
        self.write_error = ""  # the run directory could not be written (a full disk): stopped
        self.gcs: GcsForward | None = None
        self.mavsdk_log = MavsdkLog(self.run.out / "mavsdk.log")
        self._stuck: list[dict[str, Any]] = []  # this tick's no-progress interventions
        self._launch: asyncio.Task[None] | None = None  # preparation and take-offs (launch)
        self.guards: list[GuardWatch] = []  # the on-board pump guards (cropduster.service.guard)

    # ------------------------------------------------------------------ the parts' state
    @property
    def queue(self) -> ReadingQueue:
        """The ingest queue (cropduster.sensors.ingest) the sensors feed."""
        return self.feed.queue

    @property
    def validator(self) -> ReadingValidator:
        """The readings' validator: its counts and clock offset go into the summary."""
        return self.feed.validator

    @property
    def lags(self) -> list[float]:
        """Per tick: mission seconds it started after its time."""
        return self.recorder.lags

    @property
    def series(self) -> dict[str, list[float]]:
        """The amount series of total.png (t, sum of readings, estimated amount)."""
        return self.recorder.series

    # ------------------------------------------------------------------ set-up
    def link_config(self, conn: str) -> LinkConfig:
        """How to reach and fly the vehicle at `conn`, from the mission and the options."""
        v, sp = self.mission.vehicles, self.cfg.speedup
        return LinkConfig(
            connection=conn,
            origin=self.mission.field.origin,
            autopilot=Autopilot(self.cfg.autopilot),
            system_id=self.cfg.gcs_sysid,
            signing_key=self.cfg.signing_key,
            speedup=sp,
            pump_servo=int(v.pump_servo),
            pump_calibration=self.mission.sprayer.flow_calibration,  # PWM for a flow (ardupilot.py)
            heartbeat_s=0.5,  # 2 Hz: three beats in the pump guard's 1.5 s CDG_TIMEOUT
            connect_timeout_s=self.cfg.connect_timeout_s,
            ekf_timeout_s=self.cfg.ekf_timeout_s,
            link_timeout_s=float(v.link_timeout_s),
            spray_method=PumpMethod(v.pump_method),
            link_loss_action=LinkLossAction(v.link_loss_action),
            gcs_failsafe_timeout_s=float(v.gcs_failsafe_timeout_s),
            tlog=self.run.tlog_pattern(),
        )

    async def connect(self) -> None:
        """Every vehicle connected, or a LinkError naming the first that is not (all closed)."""
        if not self.links:
            opened = (
                open_detected(self.link_config(c), before_px4=self.mavsdk_log.open) for c in self.cfg.vehicles
            )
            results = await asyncio.gather(*opened, return_exceptions=True)
            bad = [r for r in results if isinstance(r, BaseException)]
            if bad:
                for r in results:
                    if isinstance(r, VehicleLink):
                        await r.close()
                first = next((r for r in bad if isinstance(r, ConfigError)), bad[0])
                if isinstance(first, asyncio.CancelledError):
                    raise first
                raise first if isinstance(first, LinkError | ConfigError) else LinkError(str(first))
            self.links = [r for r in results if isinstance(r, VehicleLink)]
        v = self.mission.vehicles
        home = np.asarray(v.initial_m, dtype=float).reshape(-1, 2)
        alt_m, load = float(v.altitude_m), float(v.payload)
        self.drones = [Drone(i, link, home[i], alt_m, load) for i, link in enumerate(self.links)]
        sysids = [d.link.state.system_id for d in self.drones]
        if len(set(sysids)) != len(sysids):
            raise LinkError(f"two --vehicle connections reach the same system id ({sysids})")
        log.info(
            "connected: %s",
            ", ".join(
                f"vehicle {d.index + 1} sysid {d.link.state.system_id} ({d.link.state.autopilot})"
                for d in self.drones
            ),
        )
        self.clocks = [ClockCheck(self.cfg.speedup) for _ in self.drones]
        for d, c in zip(self.drones, self.clocks, strict=True):
            d.link.frame_listeners.append(c.frame)

    async def open_gcs(self) -> None:
        """Forward every link's frames to --gcs-out, when given."""
        if not self.cfg.gcs_out:
            return
        try:
            ep = parse_connection(self.cfg.gcs_out)
        except ValueError as exc:
            raise ConfigError("--gcs-out", self.cfg.gcs_out, str(exc)) from None
        self.gcs = GcsForward(ep)
        await self.gcs.open(d.link for d in self.drones)

    # ------------------------------------------------------------------ the tick
    def ingest(self, t_s: float) -> ReadingBatch:
        """Validate and log what is queued as received at t_s (cropduster.service.feed)."""
        return self.feed.ingest(t_s)

    def receive(self, received_s: float) -> None:
        """Validate and log what is queued as received at mission time `received_s` (replay)."""
        self.feed.receive(received_s)

    def tick(self, t_s: float, received_s: float | None = None) -> Commands:
        """One controller tick at mission time t_s: ingest (what arrived by `received_s`,
        default each reading's own arrival), observe, decide, record, dispatch."""
        obs = self._observe(t_s, received_s)
        return self._dispatch(t_s, self.ctrl.step(t_s, obs), obs)

    async def tick_async(self, t_s: float, received_s: float | None = None) -> Commands:
        """The same tick with the controller's step in a worker thread, so that the links keep
        streaming, beating and listening while a goal update computes (no loop stall)."""
        obs = self._observe(t_s, received_s)
        cmd = await asyncio.to_thread(self.ctrl.step, t_s, obs)
        return self._dispatch(t_s, cmd, obs)

    def _observe(self, t_s: float, received_s: float | None) -> Observations:
        """The tick's readings and the team's state (its no-progress verdicts taken now: the
        links' go on meanwhile)."""
        self.t = t_s
        readings = self.feed.take(t_s, received_s)
        self._stuck = self.watchdog.no_progress(self.drones)
        flying = [p is Phase.FLYING for p in self.ctrl.phase]
        off, landed_away = self.watchdog.off_control(self.drones, flying)
        self._stuck += landed_away + self.at_field.strays(self.drones)
        if self.cfg.relaunch:
            relaunch(self.drones, off)
        stuck = {iv["vehicle"] for iv in self._stuck} | off
        return self.team.observe(t_s, readings, self.drones, self.clock, stuck, self.feed.winds)

    def _dispatch(self, t_s: float, cmd: Commands, obs: Observations) -> Commands:
        """Record the tick, then hand its commands to the drones."""
        est = estimate_summary(self.ctrl, self.area_model)
        self.recorder.record(t_s, cmd, obs, self.ctrl, est, self._stuck)
        self.team.apply(cmd, self.drones)
        return cmd

    # ------------------------------------------------------------------ the run
    async def run_loop(self) -> None:
        """Tick on the mission clock until the duration or the stop."""
        k = 0
        while not self.stop.is_set():
            t_k = k * self.period_s
            if t_k > self.duration_s + 1e-9:
                self.stop_reason = "duration"
                break
            sleep = asyncio.ensure_future(self.clock.sleep_until(t_k))
            await _first(sleep, self.stop)
            if not sleep.done():
                sleep.cancel()
                await asyncio.wait([sleep])
            if self.stop.is_set():
                break
            self.lags.append(max(self.clock.now() - t_k, 0.0))
            try:
                await self.tick_async(t_k)
            except OSError as exc:  # the run directory cannot be written: a full disk
                self.write_error = f"{exc.filename or self.run.out}: {exc.strerror or exc}"
            self.write_error = self.write_error or next(
                (d.link.write_error for d in self.drones if d.link.write_error), ""
            )
            if self.write_error:
                self.stop_reason = "write_error"
                break
            k += 1
            await asyncio.sleep(0)

    async def launch(self) -> None:
        """Prepare every vehicle, refuse the flight (ConfigError: exit 2) when one is not at the
        field (cropduster.service.startcheck), then arm and take off each one that is ready; a
        vehicle that fails its preparation is noted and stays on the ground."""
        results = await asyncio.gather(*(d.link.prepare() for d in self.drones), return_exceptions=True)
        ok = []
        for d, r in zip(self.drones, results, strict=True):
            if isinstance(r, LinkError):
                d.note(f"take-off failed: {r}")
            elif isinstance(r, BaseException):
                raise r
            else:
                ok.append(d)
        self.at_field.check_start(ok)
        for d in ok:
            if not self.stop.is_set():
                d.start(d.takeoff(False), "take-off")

    async def watch_clocks(self, period_wall_s: float = 0.25) -> None:
        """Stop the flight (pumps off, RTL/LAND) once a vehicle's own clock runs at a speed off
        --speedup by more than clocks.TOLERANCE: every time in vehicle seconds (link timeouts,
        refills, the mission clock itself) would be wrong by that factor."""
        while not self.stop.is_set():
            await asyncio.sleep(period_wall_s)
            for d, c in zip(self.drones, self.clocks, strict=True):
                r = c.mismatch()
                if r is not None:
                    self.speedup_mismatch = (
                        f"--speedup {self.cfg.speedup:g} but vehicle {d.index + 1} (sysid "
                        f"{d.link.state.system_id}) runs at speedup {r:.3g} by its own clock "
                        f"(time_boot_ms): stopped; fly again with --speedup {r:.2g}"
                    )
                    d.link.event(self.speedup_mismatch)
                    self.stop_reason = "speedup_mismatch"
                    self.stop.set()
                    return

    async def until_stopped(self, coro: Awaitable[T]) -> bool:
        """Await ``coro`` unless the stop comes first (then it is cancelled and awaited: False)."""
        task = asyncio.ensure_future(coro)
        await _first(task, self.stop)
        if task.done():
            task.result()
            return True
        task.cancel()
        with contextlib.suppress(asyncio.CancelledError):
            await task
        return False

    async def _end(self, d: Drone) -> None:
        """One drone's stop: actions cancelled, pump task ended, pump off, RTL/LAND when in the air
        (a pump-off not confirmed where it may spray noted), its last pump reports heard."""
        d.cancel_action()
        await d.stop_pump(5.0 / self.cfg.speedup)
        mark = len(d.link.events)
        try:
            if d.link.state.armed:
                await d.link.finish(self.cfg.at_end or "rtl")  # a refused pump-off is an event there
            else:
                try:
                    await d.link.set_spray(0.0)
                except LinkError as exc:
                    d.link.event(f"pump off not confirmed at the stop: {exc}")
        except Exception as exc:  # noqa: BLE001 (the stop must go on)
            d.note(f"stop: {exc}")
        refused = [w for _, w in d.link.events[mark:] if w.startswith("pump off not confirmed")]
        if refused and (d.ready or d.link.state.spray_rate > 0 or d.unsure):  # it may spray
            d.note(f"stop: {refused[0]}")
            self.pump_off_refused.append(d.index)
        await d.end_action()
        await d.last_pump_reports(self.cfg.speedup)

    async def finish(self) -> None:
        """Pumps off, then RTL/LAND for every drone in the air; links closed (never raises)."""
        self.stop.set()  # the watchdog and the clock watch end
        if self._launch is not None:  # a preparation under way ends: nothing takes off now
            self._launch.cancel()
        log.info(
            "stop (%s) at t = %.1f s: pumps off, then %s",
            self.stop_reason or "stop",
            self.t,
            str(self.cfg.at_end).upper(),
        )
        await asyncio.gather(
            *(asyncio.wait_for(self._end(d), 10.0 + 10.0 / self.cfg.speedup) for d in self.drones),
            return_exceptions=True,
        )
        if self.gcs is not None:  # the GCS sees each final mode more than once
            await self.gcs.hand_over(HANDOVER_BEATS, HANDOVER_S / self.cfg.speedup)
        for d in self.drones:
            await d.link.close()
        if self.gcs is not None:
            await self.gcs.close()

    # ------------------------------------------------------------------ the report
    def summary(self) -> dict[str, Any]:
        """The run in numbers (summary.json)."""
        lags = np.array(self.lags or [0.0])
        return {
            "mission": str(self.mission.name),
            "duration_s": self.duration_s,
            "t_end_s": self.t,
            "stopped_by": self.stop_reason or "stop",
            "period_s": self.period_s,
            "speedup": self.cfg.speedup,
            "ticks": self.recorder.ticks,
            "lag_s": dict(
                median=float(np.median(lags)), p99=float(np.percentile(lags, 99)), max=float(np.max(lags))
            ),
            "readings": dict(self.validator.counts),
            "readings_received": self.queue.received,
            "queue_overflow": self.queue.overflow,
            "readings_kernel_drops": self.queue.kernel_drops,
            "readings_missed": self.feed.missed,
            "pump_off_refused_at_stop": sorted(self.pump_off_refused),
            "vehicle_speedup": [c.rate() for c in self.clocks],
            "speedup_mismatch": self.speedup_mismatch,
            "t": self.series["t"],
            "total": self.series["total"],
            "amount_estimate": self.series["amount_estimate"],
            **self.ctrl.crew.report(),  # refills and refill_queue_s per drone (cropduster.refills)
            "vehicles": [
                {
                    "index": d.index,
                    "sysid": d.link.state.system_id,
                    "autopilot": d.link.state.autopilot,
                    "ready": d.ready,
                    "payload_left": d.payload,
                    "errors": d.errors,
                    "events": [(round(self.clock.at(t), 3), what) for t, what in d.link.events],
                }
                for d in self.drones
            ],
        }

    def never_flew(self) -> list[str]:
        """When no drone ever flew under our control, one reason per vehicle (a vehicle that
        signs its frames while we have no key is named as such); [] when one flew."""
        if any(d.ready for d in self.drones):
            return []
        out = []
        for d in self.drones:
            if d.link.state.signed_frames and self.cfg.signing_key is None:
                why = "signs its frames: give --signing-key"
            else:
                why = d.errors[0] if d.errors else "never took off"
            out.append(f"vehicle {d.index + 1} (sysid {d.link.state.system_id}) {why}")
        return out

    def write_figures(self, extra_amounts: Sequence[tuple[str, Sequence[Any], Sequence[Any]]] = ()) -> None:
        """The mission's figures into the run directory (cropduster.service.figures)."""
        write_figures(self.mission, self.recorder, self.run.out, extra_amounts)

    def gridded_frames(self) -> list[tuple[Any, ...]]:
        """The recorded estimate frames on the mission's grid (cropduster.service.figures)."""
        return gridded_frames(self.mission, self.recorder)

    def close(self) -> None:
        """The stop's last step: summary.json written and the run directory closed; MAVSDK's
        log closed (never raises)."""
        self.mavsdk_log.close()
        with contextlib.suppress(Exception):
            self.recorder.finish(self.summary())
        with contextlib.suppress(OSError):  # a full disk: the stop itself went on
            self.run.close()  # closed even when the summary could not be written


async def _flight(svc: Service, ready: Callable[[Service], None] | None) -> None:
    """Take off and tick to the stop, the pump tasks and the watches under one TaskGroup: the
    stop (`Service.finish`) ends each of them, and the group awaits them all."""
    cfg = svc.cfg
    async with asyncio.TaskGroup() as tasks:
        for d in svc.drones:
            tasks.create_task(d.pump())
        tasks.create_task(svc.watchdog.watch(svc.drones, 0.1 / cfg.speedup, svc.stop))
        tasks.create_task(svc.watch_clocks())
        svc._launch = tasks.create_task(svc.launch())
        if ready is not None:
            ready(svc)
        try:
            await svc.run_loop()
        finally:
            await svc.finish()


async def fly(
    cfg: ServiceConfig,
    *,
    ready: Callable[[Service], None] | None = None,
    connecting: Callable[[], None] | None = None,
) -> Service:
    """Run the service to the end (see the module doc); `connecting()` once a signal stops it cleanly."""
    cfg.check_spellings()  # a bad --vehicle / --gcs-out now, not once the others connected
    svc = Service(cfg)
    loop = asyncio.get_running_loop()
    for sig in (signal.SIGINT, signal.SIGTERM):
        with contextlib.suppress(NotImplementedError, RuntimeError):
            loop.add_signal_handler(sig, svc.stop.set)
    close_sensors: Callable[[], Awaitable[None]] | None = None
    try:
        log.info(
            "connecting to %d vehicles (--connect-timeout %g s)", len(cfg.vehicles), cfg.connect_timeout_s
        )
        (connecting or (lambda: None))()
        if not await svc.until_stopped(svc.connect()):
            svc.stop_reason = "signal during connect"
            return svc
        await svc.open_gcs()
        svc.guards = await prepare_team(svc.links, svc.mission, cfg.speedup, enabled=cfg.guard)
        svc.clock = MissionClock(cfg.speedup)  # mission time 0: every vehicle answered
        if cfg.sensors is not None:  # after the clock: every arrival is stamped on it
            close_sensors = await open_sensors(cfg.sensors, svc.queue)
        try:
            await _flight(svc, ready)
        except BaseExceptionGroup as group:  # one failure: raised as itself, as the CLI knows it
            if len(group.exceptions) == 1:
                raise group.exceptions[0] from None
            raise
    finally:
        if close_sensors is not None:
            with contextlib.suppress(Exception):
                await close_sensors()
        svc.close()
    return svc
