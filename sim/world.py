"""The emulator's world of a mission: the truth stepped on the simulated clock, and its plumbing.

The truth is stepped, sprayed, sampled and logged by ``cropduster.observer.host.WorldHost``, the
same host `cropduster world` runs against real vehicles' telemetry, over the TruthWorld that
`cropduster simulate` steps, so the three cannot drift. This module adds what only the emulator
has: each vehicle's position and flowing pump fraction read from its physics, the tanks sized to
the mission's payload, the ground crew's refill, and when the truth's clock starts: with the
emulator (its time 0), or held at 0 until a start signal names the mission's time 0
(``start_line``: the demo's planner sends it, so a run with a longer preparation, the pump
guard's, meets the same pest at the same mission time; docs/reference.md#the-demos-summary-and-run-directory).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from cropduster.config import Mission
from cropduster.config.refill import station_points
from cropduster.observer.host import WorldHost
from cropduster_sim.config import EmulatorConfig, check_loopback
from cropduster_sim.vehicle import Vehicle
from cropduster_sim.wind import follow_mission_wind, set_mission_wind

if TYPE_CHECKING:
    from cropduster_sim.emulator import Emulator


LEFT_L = 1e-9  # litres gathered and not yet sprayed below this are the subtraction's rounding


def parse_udp_target(text: str, allow_remote: bool = False) -> tuple[str, int]:
    """'udp:HOST:PORT' -> (numeric IP, PORT), resolved once (no lookup per datagram) and
    loopback-only unless ``allow_remote``; a clear ValueError otherwise."""
    parts = text.split(":")
    if len(parts) != 3 or parts[0] != "udp" or not parts[2].isdigit():
        raise ValueError(f"sensors_out = {text!r}: expected udp:HOST:PORT")
    port = int(parts[2])
    if not 1 <= port <= 65535:
        raise ValueError(f"sensors_out = {text!r}: port must be in 1..65535")
    return check_loopback(parts[1], allow_remote, "sensors_out"), port


class World:
    """Truth field + sprays + sensors for one emulator run: the shared WorldHost fed with each
    vehicle's position and flowing pump fraction, plus the tanks and the ground crew."""

    MAX_STEPS_PER_UPDATE = WorldHost.MAX_STEPS_PER_UPDATE

    def __init__(
        self,
        mission: Mission,
        vehicles: list[Vehicle],
        *,
        sensors_out: tuple[str, int] | None = None,
        log_dir: Path | None = None,
        spraying: bool = True,
        snapshot_every_s: float = 10.0,
        held: bool = False,
    ) -> None:
        self.mission = mission
        # the emulator time of the truth's t = 0; None while held (no step, no reading)
        self.start_s: float | None = None if held else 0.0
        self.vehicles = vehicles
        if sensors_out is not None:
            # numeric once: sendto with a hostname would resolve (blocking) every datagram
            sensors_out = (check_loopback(sensors_out[0], True, "sensors_out"), sensors_out[1])
        self.host = WorldHost(
            mission,
            [v.sysid for v in vehicles],
            sensors_out=sensors_out,
            log_dir=log_dir,
            spraying=spraying,
            snapshot_every_s=snapshot_every_s,
        )
        self.truth = self.host.truth
        self.model = self.host.model
        self.ts = self.host.ts
        self.dt_s = self.host.dt_s
        self.stats = self.host.stats
        self.history = self.host.history
        self.readings = self.host.readings
        self.max_rate = self.host.max_rate
        self.starts = np.asarray(mission.vehicles.initial_m, dtype=float)
        self._tank_setup()
        set_mission_wind((v.params for v in vehicles), mission.weather)  # SITL's SIM_WIND_SPD/DIR
        self.refill_s = float(mission.vehicles.refill_s)
        self._full_l = [v.tank.level_l for v in vehicles]
        self._down_since: list[float | None] = [None] * len(vehicles)
        n = len(vehicles)  # each tank's litres not yet sprayed by a step, and litres x where
        self._litres, self._moment = np.zeros(n), np.zeros((n, 2))
        self._tick: tuple[np.ndarray, np.ndarray] | None = None  # sprayed_l and positions, last tick
        self._first = True  # the first update: no tick before it to gather from
        self.stations = station_points(mission.refill, self.starts)  # the crew's tender, or home

    def _tank_setup(self) -> None:
        """Size each tank so that full pump empties it when the mission's payload is spent, take
        each pump from the mission's output (vehicles.pump_servo), whatever its function, and
        give it the mission's flow calibration (vehicles.flow_calibration) when it has one."""
        vm, cal = self.mission.vehicles, self.mission.sprayer.flow_calibration
        for v in self.vehicles:
            v.outputs.pump = int(vm.pump_servo)
            if cal is not None:  # the pump is the measured one: its table, its highest flow
                v.tank.calibration = cal
                v.params.set("SIM_PUMP_LPS", cal.max_l_min / 60.0)
            if self.max_rate > 0 and "SIM_PUMP_LPS" in v.params:
                litres = vm.payload / self.max_rate * self.ts * v.params["SIM_PUMP_LPS"]
                v.params.set("SIM_TANK_L", litres)
                v.tank.fill(v.params["SIM_TANK_L"])

    # ------------------------------------------------------------------ geometry
    def vehicle_xy_m(self, i: int, v: Vehicle) -> tuple[float, float]:
        """Field-local metres (x east, y north) of vehicle i: its start point plus its NED offset."""
        return float(self.starts[i, 0] + v.e), float(self.starts[i, 1] + v.n)

    # ------------------------------------------------------------------ time
    def start(self, t_s: float) -> None:
        """Start the truth's clock at emulator time ``t_s`` (once: a later call changes nothing),
        so truth time = emulator time - t_s from then on."""
        if self.start_s is None:
            self.start_s = float(t_s)

    def update(self, t_s: float) -> None:
        """Step the truth up to emulator time ``t_s`` (bounded work per call), then sample. Each
        step sprays what the tanks gave since the last step (the litres of every tick since, at
        most a step of full flow: the rest carries to the next) at the centroid of those litres
        along the track (each tick's at its mean position), so the world lays the litres the
        tanks gave where they gave them; a CSV wind sets the vehicles' SIM_WIND_* at the truth's
        time (sim/wind.py). A held world does nothing until started."""
        if self.start_s is None:
            return
        t = t_s - self.start_s
        follow_mission_wind((v.params for v in self.vehicles), self.mission.weather, t)  # a CSV's
        pos = self._positions_m()
        self._gather(pos)

        def inputs(_t: float, stepping: bool) -> tuple[np.ndarray, np.ndarray]:
            if not stepping:  # the drones' own sensors read where the drones are
                return pos, np.array([v.spray_fraction for v in self.vehicles])
            return self._next_step(pos)

        self.host.update(t, inputs, after_steps=lambda: self._refill(t))

    def _gather(self, pos: np.ndarray) -> None:
        """Add this tick's litres of each tank (and litres x the tick's mean position) to what
        the next steps spray."""
        sprayed = np.array([v.tank.sprayed_l for v in self.vehicles], dtype=float)
        self._first = self._tick is None
        if self._tick is not None:
            litres = np.maximum(sprayed - self._tick[0], 0.0)
            self._litres += litres
            self._moment += litres[:, None] * (pos + self._tick[1]) / 2.0
        self._tick = (sprayed, pos)

    def _next_step(self, pos: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(Where, each pump's share of full flow) for one step: the gathered litres' centroid
        (``pos`` when none) and those litres over a step of full flow, at most 1 (what is left
        stays gathered, at the same centroid); at the first update, nothing gathered yet, the
        flowing share now where the drones are."""
        litres = self._litres
        where = np.where(litres[:, None] > 0, self._moment / np.maximum(litres, 1e-300)[:, None], pos)
        share = np.array([v.spray_fraction for v in self.vehicles])
        if self._first:
            return pos, share
        for i, v in enumerate(self.vehicles):
            lps = float(v.params.used["SIM_PUMP_LPS"]) if "SIM_PUMP_LPS" in v.params else 0.0
            if lps > 0.0:
                share[i] = min(litres[i] / (lps * self.dt_s), 1.0)
                left = litres[i] - share[i] * lps * self.dt_s
                litres[i] = left if left > LEFT_L else 0.0  # no step for the rounding's crumbs
        self._moment = where * litres[:, None]
        return where, share

    @property
    def next_sample(self) -> float:
        """When the next sensor sample is due (simulated seconds)."""
        return self.host.next_sample

    def _refill(self, t_s: float) -> None:
        """A ground crew refills the tank of a vehicle landed and disarmed within 3 m of its
        station (`refill.station_m`, default its start point) once it has waited there
        vehicles.refill_s (logged as an event)."""
        for i, v in enumerate(self.vehicles):
            home = np.hypot(*(np.array(self.vehicle_xy_m(i, v)) - self.stations[i])) <= 3.0
            if v.armed or not v.landed or not home or v.tank.level_l >= self._full_l[i]:
                self._down_since[i] = None
                continue
            down = self._down_since[i]
            if down is None:
                self._down_since[i] = t_s
            elif t_s - down >= self.refill_s:
                v.tank.fill(self._full_l[i])
                v.event(f"tank refilled ({v.tank.level_l:.3g} l)")
                self._down_since[i] = None

    def _positions_m(self) -> np.ndarray:
        return np.array([self.vehicle_xy_m(i, v) for i, v in enumerate(self.vehicles)], dtype=float).reshape(
            -1, 2
        )

    def amount_at(self, t_s: float) -> float:
        """Truth amount (trapezoid integral) at simulated time t_s, linear between steps."""
        return self.host.amount_at(t_s)

    def close(self) -> None:
        """Close the sensors' socket and write the logs (truth.npz, amount.json with the
        emulator time the truth's clock started at, `start_s`: null when it never started)."""
        self.host.close({"start_s": self.start_s})


def emulator_config_for(mission: Mission, base: EmulatorConfig) -> EmulatorConfig:
    """The emulator configuration a mission implies: one vehicle per mission drone, homes at the
    drones' start points around the field origin (or ``base.home`` without an origin)."""
    from dataclasses import replace

    origin = mission.field.origin if mission.field.origin is not None else base.home
    starts = tuple((float(y), float(x)) for x, y in np.asarray(mission.vehicles.initial_m))
    return replace(base, vehicles=int(mission.vehicles.count), home=origin, starts_ne_m=starts)


def world_factory(
    mission: Mission,
    *,
    sensors_out: tuple[str, int] | None = None,
    log_dir: Path | None = None,
    spraying: bool = True,
    held: bool = False,
) -> Callable[[Emulator], World]:
    """A factory for ``Emulator(world_factory=...)`` building this mission's World (``held``:
    its clock waits for ``World.start``)."""

    def make(emu: Emulator) -> World:
        return World(
            mission,
            emu.vehicles,
            sensors_out=sensors_out,
            log_dir=None if log_dir is None else Path(log_dir),
            spraying=spraying,
            held=held,
        )

    return make


START_WORD = "start"  # the start signal: one line "start MONOTONIC_S"


def start_line(monotonic_s: float) -> str:
    """The start signal naming the mission's time 0 as a ``time.monotonic()`` stamp (one clock
    for every process of the machine, so the signal's own delay does not move it)."""
    return f"{START_WORD} {float(monotonic_s)!r}\n"


def parse_start_line(line: str) -> float:
    """The monotonic stamp of a start signal; a ValueError naming the line otherwise."""
    parts = line.split()
    if len(parts) != 2 or parts[0] != START_WORD:
        raise ValueError(f"start signal = {line.strip()!r}: expected '{START_WORD} MONOTONIC_S'")
    try:
        stamp = float(parts[1])
    except ValueError:
        raise ValueError(f"start signal = {line.strip()!r}: not a number") from None
    if not math.isfinite(stamp):
        raise ValueError(f"start signal = {line.strip()!r}: not finite")
    return stamp
