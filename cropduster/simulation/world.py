"""The truth: a mission's field model WITH its sources, ground-sensor sampling and spray sinks.

One module for every world that holds the real infestation: `cropduster simulate` steps it in
process, the emulator's world (sim/world.py) steps it on its simulated clock and publishes the
samples as datagrams. A planner never sees this object, only the readings it produces.

Units: positions in local metres (x east, y north), times in seconds at this interface; the
field model inside runs in model units (`field.scale_m`, `field.time_scale_s`). Spray rates are
model amount per model time unit (what `cropduster.field.Spray` takes).

Sampling rule (one for both worlds): every sample reads every ground sensor and, when
`sensors.collocated`, each drone's own downward sensor at the drone's position at that moment.
Drone sensors are read at every sample, not at the controller's goal updates (a controller
concept the truth does not know): a real collocated sensor reports on the network's period like
any other. Noise: independent N(0, sensors.noise_std) per reading, ground
sensors first, then drones, from one generator seeded by `run.seed` (or `seed`).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from cropduster.config import Mission
from cropduster.field import FieldModel, Spray
from cropduster.scenario import build_field_model, sensor_positions_model
from cropduster.sensors import ReadingBatch
from cropduster.weather.truth import DriftLedger

__all__ = ["TruthWorld", "drift_ledger", "drone_sensor_id"]


def drift_ledger(mission: Mission) -> DriftLedger:
    """A fresh drift ledger of the mission's truth: where each spray lands in its weather, and
    what drifts off the field or into a no-spray zone."""
    f = mission.field
    return DriftLedger(
        mission.weather,
        f.polygon,
        f.no_spray,
        footprint_radius_m=mission.vehicles.footprint_radius_m,
        scale_m=f.scale_m,
        bbox_min_m=f.bbox_min_m,
        dt_model=float(mission.model.dt),
    )


def drone_sensor_id(sysid: int) -> str:
    """The sensor id a drone's collocated sensor reports under (`drone-<sysid>`)."""
    return f"drone-{sysid}"


class TruthWorld:
    """The truth field of one mission, its sprays and its sensors."""

    def __init__(self, mission: Mission, *, seed: int | None = None) -> None:
        f = mission.field
        self.mission = mission
        self.model: FieldModel = build_field_model(mission)
        self.time_scale_s = float(f.time_scale_s)
        self.dt_s = float(mission.model.dt) * self.time_scale_s
        self.sensor_ids: tuple[int | str, ...] = mission.sensors.sensor_ids  # the registry's, or 0..N-1
        self.sensor_positions_m = np.asarray(mission.sensors.positions_m, dtype=float).reshape(-1, 2)
        self._sensors_model = sensor_positions_model(mission)
        self.noise_std = float(mission.sensors.noise_std)
        self.collocated = bool(mission.sensors.collocated)
        self.rng = np.random.default_rng(int(mission.run.seed) if seed is None else seed)
        # where each spray lands in the mission's weather, and what drifts off target
        self.drift = drift_ledger(mission)

    @property
    def t_s(self) -> float:
        """Truth time in seconds."""
        return float(self.model.t) * self.time_scale_s

    def amount(self) -> float:
        """The true pest amount (trapezoid integral, model units)."""
        return float(self.model.amount())

    def to_model(self, xy_m: np.ndarray) -> np.ndarray:
        """Local metres -> model units, as (k, 2)."""
        return np.asarray(self.mission.field.to_model(xy_m), dtype=float).reshape(-1, 2)

    def step(self, positions_m: np.ndarray | None = None, rates: np.ndarray | None = None) -> np.ndarray:
        """One model step with each vehicle spraying `rates[i]` at `positions_m[i]` (metres);
        returns the pest each vehicle removed (model amount, 0 for those not spraying)."""
        if positions_m is None or rates is None:
            self.model.step()
            return np.zeros(0 if rates is None else len(rates))
        sprays = self.drift.sprays(self.t_s, positions_m, rates)
        removed = np.zeros(len(np.asarray(rates).reshape(-1)))
        got = self.model.step(sprays=[s for _, s in sprays])
        for (i, _), r in zip(sprays, np.asarray(got, dtype=float).reshape(-1), strict=True):
            removed[i] = r
        return removed

    def advance(self, t_s: float, sprays: Sequence[Spray] = ()) -> np.ndarray:
        """Step until truth time t_s (seconds) with fixed sinks `sprays` (model units, every
        step); returns the total amount each spray removed."""
        return self.model.advance(t_s / self.time_scale_s, sprays=sprays)

    def sample(
        self, drone_positions_m: np.ndarray | None = None, drone_sysids: Sequence[int] | None = None
    ) -> ReadingBatch:
        """Every ground sensor (and, when collocated, each drone at its position) read now,
        with the mission's noise, stamped with the truth's time."""
        vals = self.model.sample(self._sensors_model)
        if self.noise_std > 0:
            vals = vals + self.rng.normal(0.0, self.noise_std, vals.shape)
        ids: tuple[int | str, ...] = self.sensor_ids
        pos = self.sensor_positions_m
        if self.collocated and drone_positions_m is not None and len(drone_positions_m):
            dp = np.asarray(drone_positions_m, dtype=float).reshape(-1, 2)
            dv = self.model.sample(self.to_model(dp))
            if self.noise_std > 0:
                dv = dv + self.rng.normal(0.0, self.noise_std, dv.shape)
            sysids = drone_sysids if drone_sysids is not None else range(1, len(dp) + 1)
            ids = ids + tuple(drone_sensor_id(s) for s in sysids)
            pos = np.vstack([pos, dp])
            vals = np.concatenate([vals, dv])
        return ReadingBatch(self.t_s, ids, pos, vals)
