"""`cropduster replay READINGS.csv --mission MISSION --out DIR [--speedup S]`: recorded readings
through the planner service against the emulator's vehicles, on a simulated clock.

The emulator's ArduCopter model (cropduster_sim.vehicle.Vehicle) is driven in lockstep, without sockets: each
controller tick's commands reach the vehicles as real MAVLink frames (packed and parsed, the same
messages the ArduPilot link sends: DO_SET_MODE, arm, NAV_TAKEOFF, SET_POSITION_TARGET_GLOBAL_INT
frame 6 / type_mask 3520, DO_SET_SERVO), then their physics advance one tick in 0.05 s steps.
Each recorded reading is fed at the tick it was received (`t_received_s`). Nothing depends on
the wall, so the same readings give byte-identical decisions.jsonl; `--speedup` only paces the
run (default: as fast as it computes; WEB_SPEEDUP with `--web`, which serves the live map fed by
the replay's ticks, with the recorded run's truth beside it when emulator/truth.npz is there).
"""

from __future__ import annotations

import argparse
import asyncio
import math
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from cropduster.cli.args import out_dir
from cropduster.cli.live import add_web_arguments
from cropduster.config import Mission
from cropduster.errors import LinkError
from cropduster.geo import GeoOrigin, degE7, enu_to_ned
from cropduster.link.ardupilot_telemetry import MODE_NAMES
from cropduster.link.codec import mavlink as M
from cropduster.link.codec import new_mavlink
from cropduster.link.vehicle import LinkConfig, Setpoint, VehicleLink, check_spray_rate
from cropduster_sim.telemetry import global_position_int, servo_output_raw
from cropduster_sim.vehicle import Channel, Vehicle, VehicleConfig

if TYPE_CHECKING:
    from cropduster.cli.running import Starter
    from cropduster.service.lifecycle import Service

__all__ = ["SimClock", "LockstepTeam", "LockstepLink", "replay", "configure", "run"]

PHYSICS_DT = 0.05
SETTLE = 20  # event-loop turns given to the link tasks around each physics advance
WEB_SPEEDUP = 10.0  # --web without --speedup: a map of a run computed in seconds shows nothing


def mavlink_name(enum: str, value: int) -> str:
    """A MAVLink enum value by its name (MAV_CMD_NAV_TAKEOFF), the number if it has none."""
    entry = M.enums[enum].get(value)
    return entry.name if entry is not None else f"{enum} {value}"


class SimClock:
    """A mission clock that only moves when told; link telemetry times are mission seconds."""

    def __init__(self) -> None:
        self.t = 0.0
        self.speedup = math.inf

    def now(self) -> float:
        """Mission seconds: where the lockstep run has advanced to."""
        return self.t

    def at(self, t_s: float | None) -> float:
        """A telemetry time, already in mission seconds (-inf for none)."""
        return -math.inf if t_s is None else t_s

    async def sleep_until(self, t_s: float) -> None:
        """Returns at once: the lockstep run moves the clock, not the wall."""
        return None


class _Sink(Channel):
    """The vehicle's view of its one client: keeps the COMMAND_ACKs for the link to read."""

    def __init__(self) -> None:
        super().__init__()
        self.acks: list = []

    def send(self, msg: Any) -> None:
        """Keep the vehicle's COMMAND_ACKs; the rest of its telemetry is read from its state."""
        if msg is not None and msg.get_type() == "COMMAND_ACK":
            self.acks.append(msg)


class LockstepTeam:
    """The mission's drones as emulator vehicles (homes at vehicles.initial_m around the field
    origin, the spray-drone parameters, a 5 s boot) and the clock that steps them."""

    def __init__(self, mission: Mission, boot_s: float = 5.0) -> None:
        from cropduster_sim.emulator import DEFAULT_HOME
        from cropduster_sim.params import SPRAY_DRONE_PARM, read_parm

        self.origin = mission.field.origin or DEFAULT_HOME
        params = tuple(read_parm(SPRAY_DRONE_PARM))
        self.starts = np.asarray(mission.vehicles.initial_m, dtype=float).reshape(-1, 2)
        self.vehicles: list[Vehicle] = []
        for i, (x, y) in enumerate(self.starts):
            lat, lon, _ = self.origin.to_geodetic(float(x), float(y), 0.0)
            v = Vehicle(
                VehicleConfig(i + 1, GeoOrigin(lat, lon, self.origin.alt_m), boot_s=boot_s, params=params)
            )
            v.outputs.pump = int(mission.vehicles.pump_servo)  # the pump's output, as the emulator's world
            cal = mission.sprayer.flow_calibration
            if cal is not None:  # the mission's measured pump flows by its table (sim/world.py)
                v.tank.calibration = cal
                v.params.set("SIM_PUMP_LPS", cal.max_l_min / 60.0)
            self.vehicles.append(v)
        self.clock = SimClock()
        self.links = [LockstepLink(self, i, mission) for i in range(len(self.vehicles))]
        self._waiters: list[asyncio.Future] = []
        self._tlogs: list[tuple[Any, Any]] = []
        self._wall0 = 0.0

    def log_to(self, out: Path) -> None:
        """Log each vehicle's GLOBAL_POSITION_INT and SERVO_OUTPUT_RAW at every advance into
        its vehicle-<sysid>.tlog (stamped now + mission time), as fly's links do, so the run has
        an application record (cropduster.record)."""
        from cropduster.link.tlog import TlogWriter

        self._wall0 = time.time()
        self._tlogs = [
            (TlogWriter(out / f"vehicle-{v.sysid}.tlog"), new_mavlink(v.sysid, 1)) for v in self.vehicles
        ]

    def close_logs(self) -> None:
        """Close the vehicles' tlogs."""
        for w, _ in self._tlogs:
            w.close()

    async def stepped(self) -> None:
        """Wait until the next physics advance."""
        fut = asyncio.get_running_loop().create_future()
        self._waiters.append(fut)
        await fut

    async def settle(self) -> None:
        """Give the link tasks SETTLE event-loop turns to act on what changed."""
        for _ in range(SETTLE):
            await asyncio.sleep(0)

    async def advance(self, t_s: float) -> None:
        """Every vehicle's physics to mission time t_s, their links' state refreshed, waiters woken."""
        for v in self.vehicles:
            while v.t < t_s - 1e-9:
                v.update(min(v.t + PHYSICS_DT, t_s))
        self.clock.t = t_s
        for v, (w, enc) in zip(self.vehicles, self._tlogs, strict=False):
            for m in (global_position_int(v), servo_output_raw(v)):
                w.write(bytes(m.pack(enc)), t_s=self._wall0 + t_s)
        for link in self.links:
            link.refresh()
        waiters, self._waiters = self._waiters, []
        for f in waiters:
            if not f.done():
                f.set_result(None)
        await self.settle()


class LockstepLink(VehicleLink):
    """The ArduPilot link's protocol, delivered to one in-process emulator vehicle."""

    def __init__(self, team: LockstepTeam, index: int, mission: Mission) -> None:
        super().__init__(
            LinkConfig(
                connection=f"lockstep:{index}",
                origin=team.origin,
                pump_servo=int(mission.vehicles.pump_servo),
                pump_calibration=mission.sprayer.flow_calibration,
            )
        )
        self.team = team
        self.v = team.vehicles[index]
        self.start = team.starts[index]
        self.ch = _Sink()
        self.gcs = new_mavlink(255, 190)
        self.sent_setpoints = 0

    def event(self, what: str) -> None:  # on the mission clock, not the wall
        """Log a link event on the mission clock, not the wall."""
        self.events.append((self.team.clock.t, what))

    def link_age_s(self) -> float:
        """Mission seconds since the vehicle's last telemetry."""
        t = self.state.last_telemetry_wall
        return math.inf if t is None else self.team.clock.t - t

    def deliver(self, msg) -> None:
        """Hand a message to the vehicle as a real frame (packed, then parsed)."""
        m = self.gcs.parse_buffer(bytes(msg.pack(self.gcs)))[0]
        self.v.handle(m, self.ch)

    def command(self, cmd: int, *p: float) -> int:
        """A COMMAND_LONG delivered at once; its COMMAND_ACK result."""
        params = [float(x) for x in p] + [0.0] * (7 - len(p))
        n = len(self.ch.acks)
        self.deliver(M.MAVLink_command_long_message(self.v.sysid, 1, cmd, 0, *params))
        acks = [a for a in self.ch.acks[n:] if a.command == cmd]
        del self.ch.acks[:]
        if not acks:
            raise LinkError(f"vehicle {self.v.sysid}: no COMMAND_ACK for command {cmd}")
        return acks[-1].result

    def refresh(self) -> None:
        """The link's view of the vehicle (position, mode, pump) from its state."""
        v, s = self.v, self.state
        s.system_id, s.autopilot, s.armed = v.sysid, "ardupilot", bool(v.armed)
        s.custom_mode, s.mode = int(v.mode), MODE_NAMES.get(int(v.mode), str(v.mode))  # as its HEARTBEAT
        s.x_m, s.y_m = float(self.start[0] + v.e), float(self.start[1] + v.n)
        s.alt_m, s.vx_m_s, s.vy_m_s = float(v.alt_above_home), float(v.ve), float(v.vn)
        s.ekf_ok = bool(v.ekf_ready)
        s.last_telemetry_wall = self.team.clock.t  # mission seconds (SimClock.at is identity)
        s.texts = [t for _, _, t in v.statustexts[-50:]]
        if not v.armed:
            self.flying = False
        if self.flying and self.streaming and self.target is not None:
            self._send(self.target, 3520)

    async def until(self, pred: Callable[[], bool], timeout_s: float, what: str) -> None:
        """Wait (in mission seconds) for `pred`; LinkError naming `what` after `timeout_s`."""
        end = self.team.clock.t + timeout_s
        while not pred():
            if self.team.clock.t > end:
                raise LinkError(f"vehicle {self.v.sysid}: timed out waiting for {what}")
            await self.team.stepped()

    async def connect(self) -> None:
        """Attach to the vehicle, which boots when its first client attaches."""
        self.v.attach(self.ch)
        self.refresh()

    async def prepare(self) -> None:
        """Wait for a usable position estimate, as the ArduPilot link does."""
        await self.until(lambda: self.state.ekf_ok, 120.0, "a usable position estimate")

    async def arm_and_takeoff(self, alt_m: float) -> None:
        """GUIDED, arm, NAV_TAKEOFF to `alt_m`, then wait for the climb."""
        for cmd, args in (
            (M.MAV_CMD_DO_SET_MODE, (1, 4)),
            (M.MAV_CMD_COMPONENT_ARM_DISARM, (1,)),
            (M.MAV_CMD_NAV_TAKEOFF, (0, 0, 0, 0, 0, 0, alt_m)),
        ):
            r = self.command(cmd, *args)
            if r != M.MAV_RESULT_ACCEPTED:
                raise LinkError(
                    f"vehicle {self.v.sysid}: {mavlink_name('MAV_CMD', cmd)} refused "
                    f"({mavlink_name('MAV_RESULT', r)})"
                )
        await self.until(lambda: (self.state.alt_m or 0.0) >= 0.8 * alt_m, 60.0, "the climb")
        self.flying = True
        self.event(f"takeoff to {alt_m:g} m under way")

    def _send(self, sp: Setpoint, mask: int) -> None:
        """A SET_POSITION_TARGET_GLOBAL_INT (frame 6) with type_mask `mask`."""
        lat, lon, _ = self.team.origin.to_geodetic(sp.x_m, sp.y_m, 0.0)
        vn, ve, vd = enu_to_ned(sp.vx_m_s, sp.vy_m_s, sp.vz_m_s)
        self.deliver(
            M.MAVLink_set_position_target_global_int_message(
                0,
                self.v.sysid,
                1,
                M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
                mask,
                degE7(lat),
                degE7(lon),
                sp.alt_m,
                vn,
                ve,
                vd,
                0,
                0,
                0,
                0,
                0,
            )
        )
        self.sent_setpoints += 1

    def set_target(self, sp: Setpoint) -> None:
        """The latest setpoint, streamed at each physics advance."""
        self.target = sp
        self.streaming = True

    async def _hold_at(self, sp: Setpoint) -> None:
        """Hold with a position-only target (type_mask 3576)."""
        self._send(sp, 3576)

    async def set_spray(self, rate: float) -> None:
        """The pump by DO_SET_SERVO at the PWM of `rate` (0..1): by the mission's flow
        calibration (the PWM of that share of its highest flow), else linear in SERVOn_MIN..MAX,
        as ArduPilotLink.pump_pwm."""
        rate = check_spray_rate(rate)
        n, cal = self.cfg.pump_servo, self.cfg.pump_calibration
        lo, hi = self.v.params[f"SERVO{n}_MIN"], self.v.params[f"SERVO{n}_MAX"]
        pwm = int(round(cal.pwm_for_level(rate, lo) if cal is not None else lo + rate * (hi - lo)))
        if self.command(M.MAV_CMD_DO_SET_SERVO, n, pwm) != M.MAV_RESULT_ACCEPTED:
            raise LinkError(f"vehicle {self.v.sysid}: DO_SET_SERVO {n} {pwm} refused")
        if rate != self.state.spray_rate:
            self.event(f"spray {rate:.3f} (DO_SET_SERVO {n} {pwm})")
        self.state.spray_rate = rate

    async def _end_flight(self, at_end: str) -> None:
        """RTL or LAND (`at_end`) by DO_SET_MODE."""
        self.command(M.MAV_CMD_DO_SET_MODE, 1, 6 if at_end == "rtl" else 9)

    async def close(self) -> None:
        """Detach from the vehicle."""
        return None


async def replay(
    mission: Mission,
    readings: Path,
    out: Path,
    speedup: float | None = None,
    starters: Sequence[Starter] = (),
) -> Service:
    """Run the service over the recorded readings (see the module doc), a task per starter
    beside it from the first tick to the last (the live map); returns the Service."""
    from cropduster.sensors.ingest import read_csv_readings
    from cropduster.service.lifecycle import Service
    from cropduster.service.options import ServiceConfig

    rows = list(read_csv_readings(readings))
    team = LockstepTeam(mission)
    team.log_to(out)
    n = len(team.links)
    last = max((t for t, _ in rows), default=0.0)
    cfg = ServiceConfig(
        mission=mission,
        vehicles=tuple(f"lockstep:{i}" for i in range(n)),
        out=out,
        duration_s=max(last, 1e-3),
    )
    clock: Any = team.clock  # a SimClock serves as the MissionClock (now, at, sleep_until)
    svc = Service(cfg, links=team.links, clock=clock)
    for link in team.links:
        await link.connect()
    await svc.connect()
    loop = asyncio.get_running_loop()
    pumps = [loop.create_task(d.pump()) for d in svc.drones]
    beside = [loop.create_task(start(svc)) for start in starters]
    for d in svc.drones:
        d.start(d.takeoff(True), "take-off")
    wall0 = time.monotonic()
    k, j = 0, 0
    try:
        while (t_k := k * svc.period_s) <= svc.duration_s + svc.period_s + 1e-9:
            while j < len(rows) and rows[j][0] <= t_k + 1e-9:  # as received: batch by batch
                rx = rows[j][0]
                while j < len(rows) and rows[j][0] == rx:
                    svc.queue.put(rows[j][1])
                    j += 1
                svc.receive(rx)
            svc.lags.append(0.0)
            svc.tick(t_k)
            await team.settle()
            await team.advance(t_k + svc.period_s)
            if speedup:
                await asyncio.sleep(max(0.0, wall0 + (t_k + svc.period_s) / speedup - time.monotonic()))
            k += 1
        svc.stop_reason = "end of readings"
    finally:
        for p in pumps:
            p.cancel()
        for b in beside:
            b.cancel()
        await svc.finish()
        await asyncio.gather(*pumps, *beside, return_exceptions=True)  # every task ended and awaited
        svc.run.summary(svc.summary())
        svc.run.close()
        team.close_logs()
    return svc


def configure(p: argparse.ArgumentParser) -> None:
    """The options of `cropduster replay`."""
    from cropduster.cli.fly import positive

    p.add_argument(
        "readings",
        metavar="READINGS.csv",
        type=Path,
        help="a run's readings.csv (or sensor,t,x_m,y_m,value rows)",
    )
    p.add_argument("--mission", required=True, metavar="MISSION", help="mission file (TOML)")
    p.add_argument("--out", required=True, type=out_dir, metavar="DIR", help="run directory")
    p.add_argument(
        "--speedup",
        type=positive("--speedup"),
        default=None,
        metavar="S",
        help=f"pace the simulated clock (default: as fast as it computes; {WEB_SPEEDUP:g} with --web)",
    )
    add_web_arguments(p)


def recorded_truth(readings: Path) -> Callable[[float], np.ndarray] | None:
    """The recorded run's truth at a mission time (the replay's is the recorded run's), where
    the readings' run directory has it (emulator/truth.npz and summary.json's truth_offset_s, as
    a demo leaves them); None otherwise."""
    import json

    from cropduster.cli.demo_report import truth_at

    npz, summ = readings.parent / "emulator" / "truth.npz", readings.parent / "summary.json"
    if not npz.is_file() or not summ.is_file():
        return None
    offset = json.loads(summ.read_text()).get("truth_offset_s")
    if offset is None:
        return None
    with np.load(npz) as z:
        t_truth, values = np.asarray(z["t_s"], dtype=float) - float(offset), np.asarray(z["values"])
    return lambda t_s: truth_at(t_truth, values, t_s)


def run(args: argparse.Namespace) -> int:
    """Replay the readings file (see the module doc), with the live map on --web; exit 0."""
    from cropduster.cli.fly import readings_text
    from cropduster.cli.live import web_address, web_starter
    from cropduster.config import load_mission

    web = web_address(args.web)
    if not args.readings.is_file():
        from cropduster.errors import ConfigError

        raise ConfigError("READINGS", str(args.readings), "no such file")
    mission = load_mission(args.mission)
    starters: list[Starter] = []
    speedup = args.speedup
    if web is not None:
        speedup = speedup or WEB_SPEEDUP

        def announce(url: str) -> None:
            print(f"cropduster replay: live map at {url}", flush=True)

        truth = recorded_truth(args.readings)
        starters.append(web_starter(web, args.web_token, mission, announce, truth, tiles=args.web_tiles))
    svc = asyncio.run(replay(mission, args.readings, args.out, speedup, starters))
    svc.write_figures()
    s = svc.summary()
    print(
        f"cropduster replay: {s['ticks']} ticks to t = {s['t_end_s']:.1f} s, readings "
        f"{readings_text(s['readings'])} -> {args.out}"
    )
    from cropduster.record.at_end import record_at_end  # the application record, from the tlogs

    print(f"cropduster replay: {record_at_end(args.out, mission)[1]}")
    return 0
