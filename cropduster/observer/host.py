"""Telemetry + pump output in, truth world out: the one host of a mission's truth world.

Both hosts of the truth run this module: the emulator's world (sim/world.py) feeds it each
vehicle's position and flowing pump fraction from its own physics, `cropduster world`
(cropduster/observer/service.py) from the vehicles' MAVLink telemetry. It steps the truth
(cropduster.simulation.world.TruthWorld) up to a time in seconds with bounded work per call,
sprays at rate = pump fraction x vehicles.spray_max_rate (model amount per model time unit),
samples every sensors.period_s and sends one JSON datagram per reading (cropduster.sensors),
and logs sprays.csv, readings.jsonl, truth.npz (snapshots) and amount.json.
"""

from __future__ import annotations

import csv
import json
import socket
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any

import numpy as np

from cropduster.config import Mission
from cropduster.simulation.world import TruthWorld

__all__ = ["Inputs", "WorldHost", "WorldStats", "uncontrolled_amounts"]

# (t_s, stepping) -> (positions (n, 2) metres east/north of the field origin, pump fractions
# (n,) 0..1); stepping is True when a model step sprays with them (once per step, in time
# order), False when they only place the drones' own sensors for a sample
Inputs = Callable[[float, bool], tuple[np.ndarray, np.ndarray]]


@dataclass
class WorldStats:
    """Counters of one world run (steps, readings sent, the worst lag behind the clock)."""

    steps: int = 0
    readings: int = 0
    sent: int = 0
    send_errors: int = 0
    max_lag_s: float = 0.0
    removed: dict[int, float] = field(default_factory=dict)  # sysid -> model amount removed


class WorldHost:
    """The truth of one mission for drones ``sysids``, stepped by ``update(t_s, inputs)``."""

    MAX_STEPS_PER_UPDATE = 25  # keep the caller's loop responsive; the world catches up next call

    def __init__(
        self,
        mission: Mission,
        sysids: Sequence[int],
        *,
        sensors_out: tuple[str, int] | None = None,
        log_dir: Path | None = None,
        spraying: bool = True,
        snapshot_every_s: float = 10.0,
    ) -> None:
        self.mission = mission
        self.sysids = [int(s) for s in sysids]
        self.truth = TruthWorld(mission)
        self.model = self.truth.model
        self.ts = self.truth.time_scale_s
        self.dt_s = self.truth.dt_s
        self.spraying = spraying
        self.max_rate = float(mission.vehicles.spray_max_rate)
        self.period = float(mission.sensors.period_s)
        self.next_sample = 0.0
        self.stats = WorldStats()
        self.history: list[tuple[float, float]] = [(0.0, self.model.amount())]
        self.readings: list[tuple[float, list[bytes]]] = []  # recent (t, datagrams)
        self.keep_readings = 100
        self._sock: socket.socket | None = None
        self.target = sensors_out
        if sensors_out is not None:  # a numeric address: sendto would resolve a name each time
            self.target = (sensors_out[0], int(sensors_out[1]))
            self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            self._sock.setblocking(False)
        self.log_dir = log_dir
        self._snap_every = snapshot_every_s
        self._next_snap = 0.0
        self._snap_t: list[float] = []
        self._files: list[IO[Any]] = []
        self._spray_rows: Any = None
        if log_dir is not None:
            log_dir.mkdir(parents=True, exist_ok=True)
            spray_file = open(log_dir / "sprays.csv", "w", newline="")  # noqa: SIM115
            self._spray_rows = csv.writer(spray_file)
            self._spray_rows.writerow(["t_s", "sysid", "x_m", "y_m", "rate_model", "removed_model"])
            self._read_file = open(log_dir / "readings.jsonl", "w")  # noqa: SIM115
            self._snap_path = log_dir / "truth.f64.partial"
            self._snap_file = open(self._snap_path, "wb")  # noqa: SIM115
            self._files = [spray_file, self._read_file, self._snap_file]

    @property
    def t_s(self) -> float:
        """Truth time in seconds."""
        return float(self.model.t) * self.ts

    def due(self, t_s: float) -> bool:
        """Is a model step due by time ``t_s``?"""
        return self.model.t * self.ts + self.dt_s <= t_s + 1e-9

    def update(self, t_s: float, inputs: Inputs, after_steps: Callable[[], None] | None = None) -> None:
        """Step the truth up to ``t_s`` (at most MAX_STEPS_PER_UPDATE steps, each with the
        inputs at its own end time), call ``after_steps``, then sample and snapshot when due."""
        steps = 0
        while self.due(t_s):
            if steps >= self.MAX_STEPS_PER_UPDATE:
                self.stats.max_lag_s = max(self.stats.max_lag_s, t_s - self.model.t * self.ts)
                break
            self._step(*inputs(self.t_s + self.dt_s, True))
            steps += 1
        if after_steps is not None:
            after_steps()
        if t_s >= self.next_sample:
            # stamped with the truth's time: when the truth lags (MAX_STEPS_PER_UPDATE), the
            # values are of then, not of now
            self._sample(inputs(t_s, False)[0])
            self.next_sample = max(self.next_sample + self.period, t_s - self.period)
        if self.log_dir is not None and t_s >= self._next_snap:
            self._snap_t.append(self.model.t * self.ts)  # values go to disk, not memory
            np.ascontiguousarray(self.model.values, dtype=np.float64).tofile(self._snap_file)
            self._next_snap = t_s + self._snap_every

    def _step(self, pos: np.ndarray, fractions: np.ndarray) -> None:
        """One model step with drone i spraying fractions[i] x spray_max_rate at pos[i]."""
        pos = np.asarray(pos, dtype=float).reshape(-1, 2)
        rates = np.array([f * self.max_rate if self.spraying else 0.0 for f in fractions])
        removed = self.truth.step(pos, rates)
        self.stats.steps += 1
        t_s = self.truth.t_s
        for i in np.flatnonzero(rates > 0):
            sysid, (x, y), r = self.sysids[i], pos[i], float(removed[i])
            self.stats.removed[sysid] = self.stats.removed.get(sysid, 0.0) + r
            if self._spray_rows is not None:
                self._spray_rows.writerow(
                    [f"{t_s:.3f}", sysid, f"{x:.3f}", f"{y:.3f}", f"{rates[i]:.6g}", f"{r:.6g}"]
                )
        self.history.append((t_s, self.model.amount()))

    def _sample(self, positions_m: np.ndarray) -> None:
        """Every sensor now, stamped with the truth's time (TruthWorld's sampling rule); a
        drone's own sensor only while it is known to be over the field's grid."""
        pos = np.asarray(positions_m, dtype=float).reshape(-1, 2)
        over = np.isfinite(pos).all(axis=1)  # a drone in a gap (NaN) reads nothing
        over[over] = self.model.grid.contains(self.truth.to_model(pos[over]))  # nor off the field
        batch = self.truth.sample(pos[over], [s for s, k in zip(self.sysids, over, strict=True) if k])
        frames = batch.encode()
        self.stats.readings += len(frames)
        sock, target = self._sock, self.target
        for data in frames:
            if sock is not None and target is not None:
                try:
                    sock.sendto(data, target)
                    self.stats.sent += 1
                except OSError:
                    self.stats.send_errors += 1  # nobody listening / buffer full: drop
            if self.log_dir is not None:
                self._read_file.write(data.decode() + "\n")
        self.readings.append((batch.t, frames))
        if len(self.readings) > self.keep_readings:
            del self.readings[: len(self.readings) - self.keep_readings]

    def amount_at(self, t_s: float) -> float:
        """Truth amount (trapezoid integral) at time t_s, linear between steps."""
        ts = np.array([h[0] for h in self.history])
        am = np.array([h[1] for h in self.history])
        return float(np.interp(t_s, ts, am))

    def close(self, extra: dict[str, Any] | None = None) -> None:
        """Close the socket and the logs: truth.npz from the streamed snapshots, amount.json
        (``t_s``, ``amount``, ``removed`` and any ``extra`` keys)."""
        if self._sock is not None:
            self._sock.close()
            self._sock = None
        if self.log_dir is None or not self._files:
            return
        for fh in self._files:
            fh.close()
        self._files = []
        if self._snap_t:  # streamed from disk into the npz (a memmap, not a copy in RAM)
            shape = (len(self._snap_t), *self.model.values.shape)
            values = np.memmap(self._snap_path, dtype=np.float64, mode="r", shape=shape)
            np.savez_compressed(self.log_dir / "truth.npz", t_s=np.array(self._snap_t), values=values)
            del values
        self._snap_path.unlink(missing_ok=True)
        with open(self.log_dir / "amount.json", "w") as fh:
            json.dump(
                {
                    "t_s": [h[0] for h in self.history],
                    "amount": [h[1] for h in self.history],
                    "removed": self.stats.removed,
                    **(extra or {}),
                },
                fh,
            )


def uncontrolled_amounts(mission: Mission, t_truth_s: np.ndarray) -> np.ndarray:
    """The truth amount of the same world with no spray at all, at truth times t_truth_s."""
    w = TruthWorld(mission)
    ts, am = [w.t_s], [w.amount()]
    end = float(np.max(t_truth_s)) if len(t_truth_s) else 0.0
    while w.t_s < end - 1e-9:
        w.step()
        ts.append(w.t_s)
        am.append(w.amount())
    return np.asarray(np.interp(t_truth_s, ts, am), dtype=float)
