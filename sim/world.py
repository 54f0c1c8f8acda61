"""The emulator's world of a mission: the truth stepped on the simulated clock, and its plumbing.

The truth itself (field with its sources, sensor sampling, spray sinks) is
``cropduster.simulation.world.TruthWorld``, the one `cropduster simulate` steps, so the two cannot drift.
This module adds what only the emulator needs: the truth stepped on the emulator's clock (model
time = seconds / field.time_scale_s, bounded work per tick), each vehicle whose pump runs
spraying at rate = pump fraction x vehicles.spray_max_rate, the samples published every
``sensors.period_s`` as one JSON datagram per reading (schema: ``cropduster.sensors``), the
tanks sized to the mission's payload, and the logs.
"""

from __future__ import annotations

import csv
import json
import socket
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from cropduster.config import Mission
from cropduster.simulation.world import TruthWorld
from cropduster_sim.config import check_loopback
from cropduster_sim.vehicle import Vehicle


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


@dataclass
class WorldStats:
    steps: int = 0
    readings: int = 0
    sent: int = 0
    send_errors: int = 0
    max_lag_s: float = 0.0
    removed: dict[int, float] = field(default_factory=dict)  # sysid -> model amount removed


class World:
    """Truth field + sprays + sensors for one emulator run."""

    MAX_STEPS_PER_UPDATE = 25  # keep the event loop responsive; the world catches up next tick

    def __init__(
        self,
        mission: Mission,
        vehicles: list[Vehicle],
        *,
        sensors_out: tuple[str, int] | None = None,
        log_dir: Path | None = None,
        spraying: bool = True,
        snapshot_every_s: float = 10.0,
    ) -> None:
        self.mission = mission
        self.vehicles = vehicles
        self.truth = TruthWorld(mission)
        self.model = self.truth.model
        self.ts = self.truth.time_scale_s
        self.dt_s = self.truth.dt_s
        self.spraying = spraying
        self.max_rate = float(mission.vehicles.spray_max_rate)
        self.starts = np.asarray(mission.vehicles.initial_m, dtype=float)
        self.period = float(mission.sensors.period_s)
        self.next_sample = 0.0
        self.stats = WorldStats()
        self.history: list[tuple[float, float]] = [(0.0, self.model.amount())]
        self._sock = None
        self.target = sensors_out
        if sensors_out is not None:
            # numeric once: sendto with a hostname would resolve (blocking) every datagram
            self.target = (check_loopback(sensors_out[0], True, "sensors_out"), sensors_out[1])
            self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            self._sock.setblocking(False)
        self.readings: list[tuple[float, list[bytes]]] = []  # recent (t, datagrams)
        self.keep_readings = 100
        self._log_dir = log_dir
        self._snap_every = snapshot_every_s
        self._next_snap = 0.0
        self._snap_t: list[float] = []
        self._snap_file = None
        self._spray_rows = None
        self._read_rows = None
        if log_dir is not None:
            log_dir.mkdir(parents=True, exist_ok=True)
            self._spray_file = open(log_dir / "sprays.csv", "w", newline="")  # noqa: SIM115
            self._spray_rows = csv.writer(self._spray_file)
            self._spray_rows.writerow(["t_s", "sysid", "x_m", "y_m", "rate_model", "removed_model"])
            self._read_file = open(log_dir / "readings.jsonl", "w")  # noqa: SIM115
            self._snap_path = log_dir / "truth.f64.partial"
            self._snap_file = open(self._snap_path, "wb")  # noqa: SIM115
        self._tank_setup()
        self.refill_s = float(mission.vehicles.refill_s)
        self._full_l = [v.tank.level_l for v in vehicles]
        self._down_since: list[float | None] = [None] * len(vehicles)

    def _tank_setup(self) -> None:
        """Size each tank so that full pump empties it when the mission's payload is spent, and
        take each pump from the mission's output (vehicles.pump_servo), whatever its function."""
        vm = self.mission.vehicles
        for v in self.vehicles:
            v.outputs.pump = int(vm.pump_servo)
            if self.max_rate > 0 and "SIM_PUMP_LPS" in v.params:
                litres = vm.payload / self.max_rate * self.ts * v.params["SIM_PUMP_LPS"]
                v.params.set("SIM_TANK_L", litres)
                v.tank.fill(v.params["SIM_TANK_L"])

    # ------------------------------------------------------------------ geometry
    def vehicle_xy_m(self, i: int, v: Vehicle) -> tuple[float, float]:
        """Field-local metres (x east, y north) of vehicle i: its start point plus its NED offset."""
        return float(self.starts[i, 0] + v.e), float(self.starts[i, 1] + v.n)

    # ------------------------------------------------------------------ time
    def update(self, t_s: float) -> None:
        """Step the truth up to simulated time ``t_s`` (bounded work per call), then sample."""
        steps = 0
        while self.model.t * self.ts + self.dt_s <= t_s + 1e-9:
            if steps >= self.MAX_STEPS_PER_UPDATE:
                self.stats.max_lag_s = max(self.stats.max_lag_s, t_s - self.model.t * self.ts)
                break
            self._step()
            steps += 1
        self._refill(t_s)
        if t_s >= self.next_sample:
            # stamped with the truth's time: when the truth lags (MAX_STEPS_PER_UPDATE), the
            # values are of then, not of now
            self._sample()
            self.next_sample = max(self.next_sample + self.period, t_s - self.period)
        if self._log_dir is not None and t_s >= self._next_snap:
            self._snap_t.append(self.model.t * self.ts)  # values go to disk, not memory
            np.ascontiguousarray(self.model.values, dtype=np.float64).tofile(self._snap_file)
            self._next_snap = t_s + self._snap_every

    def _refill(self, t_s: float) -> None:
        """A ground crew refills the tank of a vehicle landed and disarmed within 3 m of its
        start point once it has waited there vehicles.refill_s (logged as an event)."""
        for i, v in enumerate(self.vehicles):
            home = np.hypot(v.n, v.e) <= 3.0
            if v.armed or not v.landed or not home or v.tank.level_l >= self._full_l[i]:
                self._down_since[i] = None
                continue
            if self._down_since[i] is None:
                self._down_since[i] = t_s
            elif t_s - self._down_since[i] >= self.refill_s:
                v.tank.fill(self._full_l[i])
                v.event(f"tank refilled ({v.tank.level_l:.3g} l)")
                self._down_since[i] = None

    def _positions_m(self) -> np.ndarray:
        return np.array([self.vehicle_xy_m(i, v) for i, v in enumerate(self.vehicles)], dtype=float).reshape(
            -1, 2
        )

    def _step(self) -> None:
        pos = self._positions_m()
        rates = np.array([v.spray_fraction * self.max_rate if self.spraying else 0.0 for v in self.vehicles])
        removed = self.truth.step(pos, rates)
        self.stats.steps += 1
        t_s = self.truth.t_s
        for i in np.flatnonzero(rates > 0):
            sysid, (x, y), r = self.vehicles[i].sysid, pos[i], float(removed[i])
            self.stats.removed[sysid] = self.stats.removed.get(sysid, 0.0) + r
            if self._spray_rows is not None:
                self._spray_rows.writerow(
                    [f"{t_s:.3f}", sysid, f"{x:.3f}", f"{y:.3f}", f"{rates[i]:.6g}", f"{r:.6g}"]
                )
        self.history.append((t_s, self.model.amount()))

    def _sample(self) -> None:
        """Every sensor now, stamped with the truth's time (cropduster.simulation.world's sampling rule)."""
        batch = self.truth.sample(self._positions_m(), [v.sysid for v in self.vehicles])
        frames = batch.encode()
        self.stats.readings += len(frames)
        sock, target = self._sock, self.target
        for data in frames:
            if sock is not None:
                try:
                    sock.sendto(data, target)
                    self.stats.sent += 1
                except OSError:
                    self.stats.send_errors += 1  # nobody listening / buffer full: drop
            if self._log_dir is not None:
                self._read_file.write(data.decode() + "\n")
        self.readings.append((batch.t, frames))
        if len(self.readings) > self.keep_readings:
            del self.readings[: len(self.readings) - self.keep_readings]

    def amount_at(self, t_s: float) -> float:
        """Truth amount (trapezoid integral) at simulated time t_s, linear between steps."""
        ts = np.array([h[0] for h in self.history])
        am = np.array([h[1] for h in self.history])
        return float(np.interp(t_s, ts, am))

    def close(self) -> None:
        if self._sock is not None:
            self._sock.close()
        if self._log_dir is not None:
            self._spray_file.close()
            self._read_file.close()
            self._snap_file.close()
            if self._snap_t:  # streamed from disk into the npz (a memmap, not a copy in RAM)
                shape = (len(self._snap_t), *self.model.values.shape)
                values = np.memmap(self._snap_path, dtype=np.float64, mode="r", shape=shape)
                np.savez_compressed(self._log_dir / "truth.npz", t_s=np.array(self._snap_t), values=values)
                del values
            self._snap_path.unlink(missing_ok=True)
            with open(self._log_dir / "amount.json", "w") as fh:
                json.dump(
                    {
                        "t_s": [h[0] for h in self.history],
                        "amount": [h[1] for h in self.history],
                        "removed": self.stats.removed,
                    },
                    fh,
                )


def emulator_config_for(mission: Mission, base):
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
):
    """A factory for ``Emulator(world_factory=...)`` building this mission's World."""

    def make(emu) -> World:
        return World(
            mission,
            emu.vehicles,
            sensors_out=sensors_out,
            log_dir=None if log_dir is None else Path(log_dir),
            spraying=spraying,
        )

    return make
