"""``LiveFeed``: the live map's state built from what the planner holds at each tick.

The service calls ``tick`` once per controller tick with the tick's decision record (the dict
cropduster.service.rundir.decision_record made, interventions included), its vehicles' link
states and tank levels, and a way to read the estimate; the feed keeps what the page needs
across ticks (recent tracks, the interventions log, the as-applied coverage from the pump rate
each vehicle acknowledged) and publishes to a LiveMap. The estimate is gridded lazily: only when
a browser is due its grids, about once a second.
"""

from __future__ import annotations

import math
import time
from collections import deque
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np
from scipy.spatial import cKDTree  # imported with the feed, not at a browser's first grid
from shapely import contains_xy

from cropduster.web.coverage import AppliedCoverage
from cropduster.web.state import (
    DroneView,
    Grid,
    HeatLayers,
    InterventionView,
    MapState,
    ReadingView,
    RefillView,
    voronoi_polygons,
)

__all__ = ["LiveFeed", "Density"]

Density = Callable[[], tuple[np.ndarray, np.ndarray]]  # (points (n, 2) m, values (n,))


class LiveFeed:
    """Tick by tick state for ``livemap`` (a cropduster.web.server.LiveMap) of ``mission``."""

    def __init__(
        self,
        livemap: Any,
        mission: Any,
        *,
        track_s: float = 30.0,
        track_every_s: float = 1.0,
        max_log: int = 100,
        max_readings: int = 160,
    ) -> None:
        self.livemap = livemap
        self.polygon = mission.field.polygon
        self.bounds = tuple(float(b) for b in self.polygon.bounds)
        self.shape = (int(mission.model.ny), int(mission.model.nx))
        n = int(mission.vehicles.count)
        cov = AppliedCoverage(self.bounds, self.shape, float(mission.vehicles.footprint_radius_m))
        xx, yy = np.meshgrid(cov.xc, cov.yc)
        cov.inside = contains_xy(self.polygon, xx, yy)
        self.coverage = cov
        self.centres = np.stack([xx.ravel(), yy.ravel()], axis=1)
        self.track_every_s = float(track_every_s)
        self.tracks: list[deque[list[float]]] = [
            deque(maxlen=max(1, int(track_s / track_every_s))) for _ in range(n)
        ]
        self._track_t = [-math.inf] * n
        self.log: deque[InterventionView] = deque(maxlen=max_log)
        self._active: set[tuple[str, int | None, str]] = set()
        self._cells: tuple[bytes, list[list[list[float]]]] = (b"", [])
        self._last_t: float | None = None
        self._readings: deque[ReadingView] = deque(maxlen=max_readings)
        self._density: tuple[np.ndarray, np.ndarray] | None = None
        self._density_at = -math.inf

    def _note(self, t_s: float, record: dict[str, Any]) -> None:
        """Each intervention or event into the log once, when it starts."""
        now = {
            (iv["rule"], iv.get("vehicle"), iv.get("detail", "")) for iv in record.get("interventions", ())
        }
        now |= {(ev["kind"], ev.get("vehicle"), ev.get("reason", "")) for ev in record.get("events", ())}
        for rule, vehicle, detail in sorted(now - self._active, key=str):
            self.log.append(InterventionView(round(float(t_s), 3), rule, vehicle, detail))
        self._active = now

    def cells(self, goals: np.ndarray) -> list[list[list[float]]]:
        key = np.asarray(goals, dtype=float).tobytes()
        if key != self._cells[0]:
            self._cells = (key, voronoi_polygons(goals, self.polygon))
        return self._cells[1]

    def grid(self, points: np.ndarray, values: np.ndarray) -> Grid | None:
        """Values at scattered points to the map's cells (nearest point), None outside the field."""
        pts = np.asarray(points, dtype=float).reshape(-1, 2)
        if not len(pts):
            return None
        _, near = cKDTree(pts).query(self.centres)
        v = np.asarray(values, dtype=float)[near].reshape(self.shape)
        return Grid.from_array(np.where(self.coverage.inside, np.maximum(v, 0.0), np.nan), self.bounds)

    def readings(self, items: Sequence[tuple[float, float, float, bool, str]]) -> None:
        """Readings as validated, (x_m, y_m, value, rejected, reason): the page shows the latest
        ``max_readings`` (about one sensor period of the demo's 152 sensors by default)."""
        self._readings.extend(
            ReadingView(
                round(float(x), 2),
                round(float(y), 2),
                float(v) if math.isfinite(v) else 0.0,
                bool(bad),
                str(why),
            )
            for x, y, v, bad, why in items
        )

    def heat_due(self) -> bool:
        """True when a browser watches and the estimate last given is a heat period old: the
        time to read the estimate (``density=`` of the next tick) and no more often."""
        watched = int(self.livemap.clients) > 0
        return watched and time.monotonic() - self._density_at >= float(self.livemap.heat_period_s)

    def tick(
        self,
        t_s: float,
        record: dict[str, Any],
        vehicles: Sequence[Any],
        *,
        tank_pct: Sequence[float | None],
        last_telemetry_s: Sequence[float],
        lag_s: float | None = None,
        density: tuple[np.ndarray, np.ndarray] | Density | None = None,
        truth: Callable[[float], np.ndarray] | None = None,
        refill: RefillView | None = None,
    ) -> MapState:
        """One tick: ``vehicles`` are the links' VehicleState (x_m, y_m, vx_m_s, vy_m_s, mode,
        armed, spray_rate, battery_pct, system_id), ``last_telemetry_s`` each one's last message
        on the mission clock (-inf: never), ``density`` the estimate as (points, values) taken
        now (give it when ``heat_due()``; None keeps the last one) or a callable the map calls
        lazily (only if nothing else touches the estimate meanwhile), ``truth`` a callable
        giving the world's grid at a mission time (this tick's) where known, ``refill`` the
        refill cycle's phases and queue this tick. Publishes and returns the state."""
        if density is not None and not callable(density):
            self._density = (np.array(density[0], dtype=float), np.array(density[1], dtype=float))
            self._density_at = time.monotonic()
        dt = 0.0 if self._last_t is None else max(float(t_s) - self._last_t, 0.0)
        self._last_t = float(t_s)
        self._note(t_s, record)
        pos = np.array(
            [[np.nan if s.x_m is None else s.x_m, np.nan if s.y_m is None else s.y_m] for s in vehicles],
            dtype=float,
        ).reshape(-1, 2)
        self.coverage.add(pos, [float(s.spray_rate) for s in vehicles], dt)
        cover = record.get("in_coverage", [])
        drones = []
        for i, s in enumerate(vehicles):
            known = s.x_m is not None and s.y_m is not None
            if known and t_s - self._track_t[i] >= self.track_every_s:
                self.tracks[i].append([round(float(s.x_m), 2), round(float(s.y_m), 2)])
                self._track_t[i] = float(t_s)
            moving = math.hypot(s.vx_m_s, s.vy_m_s) > 0.2  # a heading from the velocity (compass)
            heading = round(math.degrees(math.atan2(s.vx_m_s, s.vy_m_s)) % 360, 1) if moving else None
            seen = float(last_telemetry_s[i])
            drones.append(
                DroneView(
                    index=i,
                    sysid=s.system_id,
                    x_m=round(float(s.x_m), 3) if known else None,
                    y_m=round(float(s.y_m), 3) if known else None,
                    heading_deg=heading,
                    mode=s.mode or "-",
                    armed=bool(s.armed),
                    pump=float(s.spray_rate) > 0.005,
                    pump_fraction=round(float(s.spray_rate), 3),
                    tank_pct=tank_pct[i],
                    battery_pct=s.battery_pct,
                    link_age_s=round(t_s - seen, 3) if math.isfinite(seen) else None,
                    track=list(self.tracks[i]),
                    in_coverage=bool(cover[i]) if i < len(cover) else False,
                )
            )
        goals = np.asarray(record.get("goals_m", []), dtype=float).reshape(-1, 2)
        state = MapState(
            t_s=round(float(t_s), 3),
            drones=drones,
            goals=goals.tolist(),
            cells=self.cells(goals),
            readings=list(self._readings),
            interventions=list(reversed(self.log)),
            lag_s=lag_s,
            estimate=dict(record.get("estimate", {})),
            refill=refill,
        )
        self.livemap.publish(state)
        t_now = round(float(t_s), 3)

        snap = density if callable(density) else self._density

        def layers() -> HeatLayers:
            pv = snap() if callable(snap) else snap
            est = self.grid(*pv) if pv is not None else None
            tru = Grid.from_array(truth(t_now), self.bounds) if truth is not None else None
            return HeatLayers(t_s=t_now, estimate=est, truth=tru, coverage=self.coverage.grid())

        self.livemap.publish_heat(layers)
        return state
