"""Drift in the truth: where each spray of a truth step lands, and the ledger of what landed where.

Every truth world (``simulate``, the emulator's world, ``cropduster world``, replay) steps
cropduster.simulation.world.TruthWorld, which hands its sprays through DriftLedger.sprays: each
release at the drone's position lands as the drift model's disc (cropduster.weather.drift: moved
``h u / v_s`` downwind, grown by the turbulence's scatter), and the ledger splits its mass
(rate x dt, model amount) between disjoint targets: ``on_target`` (the field outside every
no-spray zone), ``off_field``, and ``no_spray[i]`` (zone i inside the field; the water buffers
are no-spray zones too). The targets partition the plane, so on_target + drift loss = sprayed.

In wind the field model gets the spray at its landing disc with its rate cut to the share that
lands in the field; in a calm mission the sprays are exactly the windless ones (the footprint's
mass on the grid's nodes, docs/design.md "Sources and sprays"), so a calm truth is unchanged.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import shapely
from shapely.geometry import Polygon, box
from shapely.geometry.base import BaseGeometry

from cropduster.field import Spray
from cropduster.weather.drift import deposit_fractions
from cropduster.weather.spec import WeatherSpec

__all__ = ["DriftLedger", "OFF_FIELD", "ON_TARGET", "drift_report"]

ON_TARGET = "on_target"
OFF_FIELD = "off_field"


def drift_report(deposit: dict[str, float], kill_per_l: float | None = None) -> dict[str, object]:
    """A ledger's deposit per target (model amount) as summary.json carries it: `sprayed`,
    `on_target`, `off_field`, `no_spray` (per zone, in the mission's order), and with a product
    the same in litres of tank mix (amount / `product.kill_per_l`) under the application
    record's names: `sprayed_l`, `on_target_l`, `outside_field_l`, `no_spray_l` (every zone
    and water buffer together), `no_spray_zones_l`."""
    zones = [float(v) for k, v in deposit.items() if k.startswith("no_spray[")]
    sprayed = float(sum(deposit.values()))
    on, off = float(deposit.get(ON_TARGET, 0.0)), float(deposit.get(OFF_FIELD, 0.0))
    out: dict[str, object] = {"sprayed": sprayed, ON_TARGET: on, OFF_FIELD: off, "no_spray": zones}
    if kill_per_l is not None and kill_per_l > 0:
        k = float(kill_per_l)
        out |= {
            "sprayed_l": sprayed / k,
            "on_target_l": on / k,
            "outside_field_l": off / k,
            "no_spray_l": sum(zones) / k,
            "no_spray_zones_l": [z / k for z in zones],
        }
    return out


class DriftLedger:
    """The landing of a team's sprays in the mission's weather, and the mass per target (model
    amount) since the start: `sprayed` in all, `deposit[target]` where it landed."""

    def __init__(
        self,
        weather: WeatherSpec,
        field_m: Polygon,
        no_spray_m: Sequence[Polygon],
        *,
        footprint_radius_m: float,
        scale_m: float,
        bbox_min_m: np.ndarray,
        dt_model: float,
    ) -> None:
        self.weather = weather
        self.radius_m = float(footprint_radius_m)
        self.scale_m = float(scale_m)
        self.bbox_min_m = np.asarray(bbox_min_m, dtype=float).reshape(2)
        self.dt_model = float(dt_model)
        far = box(*np.asarray(field_m.buffer(1e4).bounds))
        targets: dict[str, BaseGeometry] = {OFF_FIELD: far.difference(field_m)}
        taken: BaseGeometry = Polygon()
        for i, zone in enumerate(no_spray_m):
            part = zone.intersection(field_m).difference(taken)
            targets[f"no_spray[{i}]"] = part
            taken = taken.union(part)
        targets[ON_TARGET] = field_m.difference(taken)
        self.targets = targets
        for g in targets.values():
            shapely.prepare(g)
        self._inner: dict[float, dict[str, BaseGeometry]] = {}  # radius -> targets eroded by it
        self.sprayed = 0.0
        self.deposit = dict.fromkeys(targets, 0.0)

    def loss(self) -> dict[str, float]:
        """Drift loss per target: every target but the field's sprayable part (model amount)."""
        return {k: v for k, v in self.deposit.items() if k != ON_TARGET}

    def _eroded(self, radius_m: float) -> dict[str, BaseGeometry]:
        """Each target shrunk by `radius_m`: a disc centred in one lies wholly in that target."""
        key = round(radius_m, 6)
        if key not in self._inner:
            if len(self._inner) > 64:
                self._inner.clear()
            inner = {k: g.buffer(-radius_m) for k, g in self.targets.items()}
            for g in inner.values():
                shapely.prepare(g)
            self._inner[key] = inner
        return self._inner[key]

    def fractions(self, centres_m: np.ndarray, radius_m: float) -> list[dict[str, float]]:
        """Per disc of `radius_m` at each of `centres_m`, the fraction landing in each target."""
        c = np.asarray(centres_m, dtype=float).reshape(-1, 2)
        out: list[dict[str, float] | None] = [None] * len(c)
        for k, g in self._eroded(radius_m).items():
            whole = shapely.contains_xy(g, c[:, 0], c[:, 1]) if not g.is_empty else np.zeros(len(c), bool)
            for i in np.flatnonzero(whole):
                if out[i] is None:
                    out[i] = {t: float(t == k) for t in self.targets}
        return [
            f if f is not None else deposit_fractions(c[i], radius_m, self.targets) for i, f in enumerate(out)
        ]

    def sprays(self, t_s: float, positions_m: np.ndarray, rates: np.ndarray) -> list[tuple[int, Spray]]:
        """(vehicle index, Spray in model units) for every vehicle spraying `rates[i]` (model
        amount per model time) at `positions_m[i]` (metres) during the step from `t_s`; books
        each release's mass to the targets it lands on."""
        pos = np.asarray(positions_m, dtype=float).reshape(-1, 2)
        r = np.asarray(rates, dtype=float).reshape(-1)
        on = np.flatnonzero(r > 0)
        if len(on) == 0:
            return []
        w = self.weather
        calm = w.calm
        u = np.zeros(2) if calm else w.vector(t_s)
        model = w.drift
        centres = pos[on] + model.offset_m(u)
        radius_m = self.radius_m if calm else model.landing(np.zeros(2), self.radius_m, u, w.turbulence)[1]
        fr = self.fractions(centres, radius_m)
        out = []
        for i, c, f in zip(on, centres, fr, strict=True):
            mass = float(r[i]) * self.dt_model
            self.sprayed += mass
            for k, v in f.items():
                self.deposit[k] += mass * v
            rate = float(r[i]) if calm else float(r[i]) * max(0.0, 1.0 - f[OFF_FIELD])
            if rate <= 0.0:
                continue
            cm = (c - self.bbox_min_m) / self.scale_m
            out.append((int(i), Spray((float(cm[0]), float(cm[1])), rate, radius_m / self.scale_m)))
        return out
