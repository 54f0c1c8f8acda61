"""`cropduster world`: the mission's truth world hosted beside any MAVLink vehicles, fed by what
an independent observer hears from them.

Each vehicle is watched over its own ObserverLink. The world's clock is the vehicles' own
(time_boot_ms): the first --observe vehicle's boot time is world time; another vehicle's boot
time maps onto it by an offset measured from the least-delayed frames of both (a frame arrives
late, never early). The truth (cropduster.observer.host.WorldHost, the emulator's world too) is
stepped up to the latest time every vehicle still heard from is known for, each step with the
vehicles' interpolated positions and held pump outputs (cropduster.observer.track); a vehicle
silent longer than gap_s is a gap: no spray, no collocated reading, and the world goes on with
the others (or waits, when all are silent, and catches up once they are heard again).

Ends on stop() (SIGINT/SIGTERM from the CLI), at --duration world seconds, or with a
CropdusterError (an --observe unreachable, a pump output not configured, a vehicle clock that
does not run at --speedup); the run directory is written in every case.
"""

from __future__ import annotations

import asyncio
import csv
import json
import math
import socket
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from cropduster.config import Mission
from cropduster.errors import ConfigError, CropdusterError, LinkError
from cropduster.geo import GeoOrigin, from_degE7
from cropduster.link.codec import mavlink
from cropduster.observer.host import WorldHost, uncontrolled_amounts
from cropduster.observer.link import ObserverLink
from cropduster.observer.track import Track
from cropduster.service.clocks import ClockCheck

__all__ = ["WorldConfig", "WorldService", "parse_sensors_out"]

M = mavlink
TICK_S = 0.02  # wall seconds between world updates
REREQUEST_WALL_S = 2.0  # ask a silent vehicle for its streams again this often
VERDICT_WALL_S = 5.0  # wall seconds of a vehicle's clock heard before --speedup is judged


def parse_sensors_out(text: str) -> tuple[str, int]:
    """'udp:HOST:PORT' -> (numeric IPv4, port), resolved once; a ConfigError naming it."""
    parts = text.split(":")
    if len(parts) != 3 or parts[0] != "udp" or not parts[2].isdigit() or not (1 <= int(parts[2]) <= 65535):
        raise ConfigError("--sensors-out", text, "expected udp:HOST:PORT (port 1..65535)")
    try:
        addr = socket.getaddrinfo(parts[1], None, socket.AF_INET, socket.SOCK_DGRAM)[0][4][0]
    except (OSError, UnicodeError) as exc:
        raise ConfigError("--sensors-out", text, f"cannot resolve ({exc})") from None
    return str(addr), int(parts[2])


@dataclass(frozen=True)
class WorldConfig:
    """What `cropduster world` runs: the mission, the observed vehicles, where readings go."""

    mission: Mission
    observe: tuple[str, ...]
    sensors_out: tuple[str, int] | None
    out: Path
    speedup: float = 1.0  # vehicle seconds per wall second (SITL's or the emulator's --speedup)
    duration_s: float | None = None  # world seconds; None: until stop()
    gap_s: float = 3.0  # vehicle seconds of silence that make a gap
    rate_hz: float = 10.0  # of GLOBAL_POSITION_INT and SERVO_OUTPUT_RAW (vehicle time)
    connect_timeout_s: float = 30.0  # wall seconds for each vehicle's first HEARTBEAT
    spraying: bool = True

    def __post_init__(self) -> None:
        if not self.observe:
            raise ConfigError("--observe", None, "give at least one vehicle connection")
        if len(self.observe) != int(self.mission.vehicles.count):
            raise ConfigError(
                "--observe",
                len(self.observe),
                f"the mission has vehicles.count = {self.mission.vehicles.count} drones: observe each once",
            )
        for name, v in (("--speedup", self.speedup), ("--gap-s", self.gap_s), ("--rate-hz", self.rate_hz)):
            if not (math.isfinite(v) and v > 0):
                raise ConfigError(name, v, "must be a positive number")


@dataclass
class _Vehicle:
    """One observed vehicle: its link, telemetry track, clock check and boot-time offset."""

    link: ObserverLink
    track: Track | None = None
    clock: ClockCheck | None = None
    lead_s: float = math.inf  # min over frames of (wall x speedup - boot time)
    boot_s: float = -1.0
    asked_wall: float = 0.0  # when the streams were last asked for
    first_wall: float | None = None  # when its clock was first sampled
    suspect_wall: float | None = None  # since when its clock has contradicted --speedup
    reconnecting: asyncio.Task[None] | None = None


class WorldService:
    """The observer world: ``await run()`` connects, hosts the truth, writes the run directory."""

    def __init__(self, cfg: WorldConfig) -> None:
        self.cfg = cfg
        m = cfg.mission
        if m.field.origin is None:
            raise ConfigError(
                "field.origin",
                None,
                "the world needs the field's geodetic origin to place the vehicles' GLOBAL_POSITION_INT",
            )
        self.origin: GeoOrigin = m.field.origin
        self.vehicles = [_Vehicle(ObserverLink(c, self._message, rate_hz=cfg.rate_hz)) for c in cfg.observe]
        self.host: WorldHost | None = None
        self.world_s = 0.0  # the time the truth has been asked to reach
        self._stop = asyncio.Event()
        self.refills = 0
        self._telemetry: Any = None  # telemetry.csv: every position heard, on the world's clock

    # ------------------------------------------------------------------ telemetry
    def _message(self, link: ObserverLink, msg: Any, wall: float) -> None:
        v = next(x for x in self.vehicles if x.link is link)
        kind = msg.get_msgId()
        if kind == M.MAVLINK_MSG_ID_HEARTBEAT and v.track is not None:
            v.track.armed = bool(msg.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED)
        elif kind == M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT:
            boot = msg.time_boot_ms / 1000.0
            if v.clock is not None:
                v.clock.sample(wall, boot)
                if v.first_wall is None:
                    v.first_wall = wall
            if boot < v.boot_s - 1.0:
                v.lead_s = math.inf  # a reboot: its clock starts again
            v.boot_s = boot
            v.lead_s = min(v.lead_s, wall * self.cfg.speedup - boot)
            if msg.lat == 0 and msg.lon == 0:
                return  # no position yet (an autopilot before its GPS fix sends zeros)
            e, n, _ = self.origin.to_enu(from_degE7(msg.lat), from_degE7(msg.lon))
            self._record(v, "pos", boot, (e, n), wall)
            tr = v.track
            if self._telemetry is not None and tr is not None and tr.t and tr.t[-1] == boot + self._offset(v):
                held = tr.pump_pwm[-1] if tr.pump_pwm else ""
                self._telemetry.writerow(
                    [
                        f"{tr.t[-1]:.3f}",
                        tr.sysid,
                        f"{e:.3f}",
                        f"{n:.3f}",
                        f"{msg.relative_alt / 1000:.2f}",
                        held,
                        int(tr.armed),
                    ]
                )
        elif kind == M.MAVLINK_MSG_ID_SERVO_OUTPUT_RAW and v.track is not None:
            ch = v.track.pump.channel
            pwm = getattr(msg, f"servo{ch}_raw", None) if msg.port == 0 else None
            if pwm is not None:
                self._record(v, "pump", self._unwrap_us(v, msg.time_usec), float(pwm))

    @staticmethod
    def _unwrap_us(v: _Vehicle, time_usec: int) -> float:
        """SERVO_OUTPUT_RAW's uint32 microseconds (wrapping every 71.6 min) near the boot time."""
        wrap = 2**32 / 1e6
        t = time_usec / 1e6
        if v.boot_s > 0:
            t += round((v.boot_s - t) / wrap) * wrap
        return t

    def _offset(self, v: _Vehicle) -> float:
        """World seconds minus this vehicle's boot seconds (0 for the reference vehicle)."""
        ref = self.vehicles[0]
        if v is ref or not math.isfinite(v.lead_s) or not math.isfinite(ref.lead_s):
            return 0.0
        return v.lead_s - ref.lead_s

    def _record(self, v: _Vehicle, what: str, boot: float, value: Any, wall: float = -math.inf) -> None:
        if v.track is None:
            return
        t = boot + self._offset(v)
        if what == "pos":
            x, y = value
            v.track.add_position(t, x, y, wall)
        else:
            v.track.add_pump(t, value)

    # ------------------------------------------------------------------ the world
    def _inputs(self, t_s: float, stepping: bool) -> tuple[np.ndarray, np.ndarray]:
        """Positions and pump fractions of every vehicle at world time t_s; a model step
        (``stepping``) spends the tanks and lets the ground crew refill them."""
        tracks = [v.track for v in self.vehicles if v.track is not None]
        pos = np.array([tr.position_at(t_s) for tr in tracks], dtype=float).reshape(-1, 2)
        frac = np.array([tr.pump_at(t_s) for tr in tracks], dtype=float)
        if stepping and self.host is not None:
            dt_model = self.host.dt_s / self.host.ts
            for tr, f in zip(tracks, frac, strict=True):
                tr.stepped(t_s)
                tr.spend(float(f), self.host.max_rate, dt_model)
                if tr.crew(t_s):
                    self.refills += 1
        return pos, frac

    def target_s(self) -> float | None:
        """The world time every vehicle still heard from (within gap_s of vehicle time, in
        wall seconds: simulators that run at different paces under load are not silent) is
        known up to; None when none is heard."""
        tracks = [v.track for v in self.vehicles if v.track is not None and v.track.t]
        now = time.monotonic()
        live = [tr.latest_s for tr in tracks if not tr.silent(now, self.cfg.speedup)]
        known = [t for t in live if t is not None]
        return min(known) if known else None

    def _check_clocks(self, now: float) -> None:
        """A CropdusterError when a vehicle's clock contradicts --speedup, judged once it was
        heard for VERDICT_WALL_S and still contradicting it VERDICT_WALL_S later: a router's
        backlog at the start arrives in one burst, and a loaded router or machine delays frames
        by seconds at a time, which a window twice as long outweighs. ``now``: monotonic wall s."""
        for v in self.vehicles:
            if v.clock is None or v.first_wall is None or now - v.first_wall < VERDICT_WALL_S:
                continue
            r = v.clock.mismatch()
            if r is None:
                v.suspect_wall = None
            elif v.suspect_wall is None:
                v.suspect_wall = now
            elif now - v.suspect_wall >= VERDICT_WALL_S:
                raise CropdusterError(
                    f"--speedup = {self.cfg.speedup:g}: vehicle sysid {v.link.sysid} "
                    f"({v.link.conn}) runs at {r:.3g} vehicle seconds per wall second "
                    "(its time_boot_ms); give the speedup it runs at"
                )

    async def _connect(self) -> None:
        m = self.cfg.mission
        timeout = self.cfg.connect_timeout_s
        await asyncio.gather(*(v.link.open(timeout) for v in self.vehicles))
        pumps = await asyncio.gather(
            *(v.link.read_pump(int(m.vehicles.pump_servo), min(timeout, 10.0)) for v in self.vehicles)
        )
        seen: dict[int, str] = {}
        for v, pump in zip(self.vehicles, pumps, strict=True):
            sysid = int(v.link.sysid or 0)
            if sysid in seen:
                raise LinkError(
                    f"--observe {v.link.conn}: sysid {sysid} is already observed on "
                    f"{seen[sysid]} (give each vehicle its own SYSID_THISMAV)"
                )
            seen[sysid] = v.link.conn
            v.clock = ClockCheck(self.cfg.speedup)
            v.track = Track(
                sysid, pump, self.cfg.gap_s, float(m.vehicles.payload), float(m.vehicles.refill_s)
            )
            if m.refill is not None and m.refill.station_m is not None:  # the crew's tender
                v.track.station = (float(m.refill.station_m[0]), float(m.refill.station_m[1]))

    def stop(self) -> None:
        """End the run at the next tick (the run directory is still written)."""
        self._stop.set()

    async def run(self, on_ready: Callable[[WorldService], None] | None = None) -> dict[str, Any]:
        """Connect, host the world until stopped (``on_ready`` once every vehicle is
        observed), write the run directory (summary.json, telemetry.csv, and the host's
        sprays.csv, readings.jsonl, truth.npz, amount.json); the summary."""
        cfg = self.cfg
        cfg.out.mkdir(parents=True, exist_ok=True)
        t0 = time.monotonic()
        try:
            await self._connect()
            self.host = WorldHost(
                cfg.mission,
                [int(v.link.sysid or 0) for v in self.vehicles],
                sensors_out=cfg.sensors_out,
                log_dir=cfg.out,
                spraying=cfg.spraying,
            )
            if on_ready is not None:
                on_ready(self)
            with open(cfg.out / "telemetry.csv", "w", newline="") as fh:
                self._telemetry = csv.writer(fh)
                self._telemetry.writerow(["t_s", "sysid", "x_m", "y_m", "alt_rel_m", "pump_pwm", "armed"])
                try:
                    await self._loop()
                finally:
                    self._telemetry = None
        except CropdusterError as exc:
            self._finish(time.monotonic() - t0, error=" ".join(str(exc).split()))
            raise
        finally:
            for v in self.vehicles:
                await v.link.close()
        return self._finish(time.monotonic() - t0)

    async def _loop(self) -> None:
        host = self.host
        assert host is not None
        while not self._stop.is_set():
            self._check_clocks(time.monotonic())
            self._revive(time.monotonic())
            target = self.target_s()
            end = self.cfg.duration_s
            if target is not None and end is not None:
                target = min(target, end)
            if target is not None and target > self.world_s:
                self.world_s = target
            if target is not None:
                host.update(self.world_s, self._inputs)
            if self.cfg.duration_s is not None and host.t_s >= self.cfg.duration_s - host.dt_s:
                break
            try:
                await asyncio.wait_for(self._stop.wait(), TICK_S)
            except TimeoutError:
                pass

    def _revive(self, now: float) -> None:
        """A silent vehicle is asked for its streams again every REREQUEST_WALL_S; a closed
        connection (TCP dropped) is reopened in the background."""
        for v in self.vehicles:
            if now - v.link.last_wall <= REREQUEST_WALL_S or now - v.asked_wall <= REREQUEST_WALL_S:
                continue
            v.asked_wall = now
            tr = v.link.transport
            if tr is not None and tr.closed and (v.reconnecting is None or v.reconnecting.done()):
                v.reconnecting = asyncio.create_task(v.link.reconnect())
            else:
                v.link.rerequest()

    def _finish(self, wall_s: float, error: str | None = None) -> dict[str, Any]:
        """summary.json: the truth on the world's clock (`t`, `amount_truth`, final/peak), the
        same world without control over the same span, the sprays, gaps and vehicles."""
        host = self.host
        gaps = [g.as_dict() for v in self.vehicles if v.track is not None for g in v.track.gaps]
        info = [
            {
                "observe": v.link.conn,
                "sysid": v.link.sysid,
                "offset_s": self._offset(v),
                "autopilot": v.link.autopilot,
                "version": v.link.version,
                "pump": None if v.track is None else vars(v.track.pump),
            }
            for v in self.vehicles
        ]
        s: dict[str, Any] = {
            "mission": self.cfg.mission.name,
            "wall_s": wall_s,
            "vehicles": info,
            "gaps": gaps,
            "error": error,
        }
        if host is not None and host.history:
            host.close({"gaps": gaps})
            hist = np.array(host.history, dtype=float).reshape(-1, 2)
            every_s = np.searchsorted(hist[:, 0], np.arange(0.0, hist[-1, 0]))  # one a second
            keep = np.unique(np.append(every_s[every_s < len(hist)], len(hist) - 1))
            t, amount = hist[keep, 0], hist[keep, 1]
            base = uncontrolled_amounts(self.cfg.mission, t)
            s.update(
                {
                    "t": t.tolist(),
                    "amount_truth": amount.tolist(),
                    "amount_uncontrolled": base.tolist(),
                    "final_over_peak": _fop(amount),
                    "uncontrolled_final_over_peak": _fop(base),
                    "t_end_s": host.t_s,
                    "steps": host.stats.steps,
                    "readings_sent": host.stats.sent,
                    "refills": self.refills,
                    "removed_by_sysid": {str(k): r for k, r in host.stats.removed.items()},
                    "snapshots": "truth.npz",
                    "sprays": "sprays.csv",
                }
            )
        (self.cfg.out / "summary.json").write_text(json.dumps(s, indent=1))
        return s


def _fop(a: np.ndarray) -> float:
    """Final over peak of an amount series (0 when empty or never positive)."""
    return float(a[-1] / np.max(a)) if len(a) and np.max(a) > 0 else 0.0
