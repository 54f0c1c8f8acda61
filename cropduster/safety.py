"""The safety layer: every command the Controller emits passes through it where it leaves.

Rules (local metres, x east / y north):
- A goal or setpoint outside the allowed region, the field polygon shrunk by `margin_m` plus
  ENCODING_GUARD_M (when that leaves a non-empty polygon) minus the no-spray zones grown by the
  same guard, is moved to the region's nearest point and the clamp is reported. A clamped
  setpoint acts as a wall for the virtual vehicle. (The guard: a setpoint travels as integer
  1e-7 degrees, which moves it by up to 0.8 cm; a point clamped onto the fence or a zone's edge
  could land just past it. On fields under 20 m across, the model-unit test fields, the guard
  is 1e-3 x their size.)
- Setpoints closer than `vehicles.min_separation_m` are pushed apart along the line joining
  them (symmetrically, then clamped again, until every pair is separated or the region cannot
  hold them: reported either way).
- Spray is allowed only when the vehicle's position is inside the field, the tank is not
  empty, the link is up (telemetry within `vehicles.link_timeout_s`), the footprint disc (radius
  r around the vehicle) stays farther than r + margin from every no-spray zone, the disc lies
  inside the field polygon, the vehicle has not been sent home (RTL/LAND/failsafe until its next
  takeoff), and the dose it would add keeps every grid node at or below `control.max_dose` (the
  overdose guard). The disc may hang past the field's bounding-box edges by `overhang_m`
  (`vehicles.spray_overhang_m`, default 0: nothing lands past a real field's edge; the paper's
  examples allow it, their domain edge being a model boundary, not a neighbour's land), never
  past a polygon edge inside the box (an L-field's notch). Tolerance 1e-9 x field size.
- Events: the pump is switched off BEFORE any RTL, LAND or failsafe of a drone whose pump may
  be running (ArduPilot's own sprayer keeps spraying through an RTL failsafe: ArduPilot
  issue #23927): a missing PUMP_OFF is inserted, reported, and `pump_off_violations` finds it in any
  stream of commands.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np
import shapely
from shapely.geometry import Point, Polygon
from shapely.ops import nearest_points

from cropduster.controller_io import (
    STOP_KINDS,
    Clamp,
    Commands,
    Event,
    EventKind,
    Intervention,
    Observations,
)
from cropduster.field import Grid, Spray

ENCODING_GUARD_M = 0.02  # > the 0.8 cm a degE7 (1e-7 degree) rounding can move a point

__all__ = [
    "ENCODING_GUARD_M",
    "Clamp",
    "Geofence",
    "SprayGate",
    "DoseGuard",
    "SafetyLayer",
    "separate",
    "link_ok",
    "pump_off_violations",
]


@dataclass(frozen=True)
class Geofence:
    """The field polygon (and no-spray zones) with point clamps and spray checks."""

    polygon: Polygon
    no_spray: tuple[Polygon, ...] = ()
    margin_m: float = 0.0
    overhang_m: float = 0.0
    _inner: Polygon = field(init=False, repr=False, compare=False)
    _zones: object = field(init=False, repr=False, compare=False)
    _off_field: object = field(init=False, repr=False, compare=False)
    _beyond: object = field(init=False, repr=False, compare=False)
    _tol: float = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        if not isinstance(self.polygon, Polygon) or self.polygon.is_empty:
            raise ValueError(f"polygon = {self.polygon!r}: need a non-empty shapely Polygon")
        if not self.margin_m >= 0:
            raise ValueError(f"margin_m = {self.margin_m!r}: must be >= 0")
        if not self.overhang_m >= 0:
            raise ValueError(f"overhang_m = {self.overhang_m!r}: must be >= 0")
        xmin, ymin, xmax, ymax = self.polygon.bounds
        guard = min(ENCODING_GUARD_M, 1e-3 * max(xmax - xmin, ymax - ymin))  # full from 20 m
        inner = self.polygon.buffer(-(self.margin_m + guard))
        if inner.is_empty:
            inner = self.polygon
        object.__setattr__(self, "no_spray", tuple(self.no_spray))
        zones = shapely.union_all(list(self.no_spray)) if self.no_spray else None
        if zones is not None:  # the zones grown by the same guard: a rounded point stays out
            allowed = inner.difference(zones.buffer(guard))
            if allowed.is_empty or not allowed.area > 0:
                raise ValueError("no_spray: the zones cover the whole field: nowhere is left to fly or spray")
            inner = allowed
        shapely.prepare(inner)
        object.__setattr__(self, "_inner", inner)
        if zones is not None:
            shapely.prepare(zones)
        shapely.prepare(self.polygon)
        object.__setattr__(self, "_zones", zones)
        xmin, ymin, xmax, ymax = self.polygon.bounds
        bbox = shapely.box(xmin, ymin, xmax, ymax)
        off = bbox.difference(self.polygon)
        off = None if off.is_empty or off.area == 0 else off
        if off is not None:
            shapely.prepare(off)
        object.__setattr__(self, "_off_field", off)
        beyond = bbox.exterior  # the nearest point past the box lies on its edge
        shapely.prepare(beyond)
        object.__setattr__(self, "_beyond", beyond)
        object.__setattr__(self, "_tol", 1e-9 * max(xmax - xmin, ymax - ymin))

    def contains(self, xy: np.ndarray) -> np.ndarray:
        """Inside-or-on-boundary test for points (k, 2)."""
        pts = np.asarray(xy, dtype=float).reshape(-1, 2)
        inside: np.ndarray = shapely.covers(self.polygon, shapely.points(pts))
        return inside

    @property
    def allowed_region(self) -> Polygon:
        """Where goals and setpoints may be: the shrunk field minus the no-spray zones."""
        return self._inner

    def clamp(self, goals: np.ndarray) -> tuple[np.ndarray, list[Clamp]]:
        """Points (k, 2) with every one outside the allowed region moved to its nearest point."""
        g = np.array(goals, dtype=float).reshape(-1, 2)
        out: list[Clamp] = []
        inside = shapely.covers(self._inner, shapely.points(g))
        for i in np.flatnonzero(~inside):
            q = nearest_points(self._inner, Point(g[i]))[0]
            req = (float(g[i, 0]), float(g[i, 1]))
            g[i] = (q.x, q.y)
            out.append(Clamp(int(i), req, (q.x, q.y)))
        return g, out

    def footprint_clear(self, xy: np.ndarray, radius_m: float) -> np.ndarray:
        """True where the footprint disc around each point, grown by the margin, touches no
        no-spray zone."""
        pts = np.asarray(xy, dtype=float).reshape(-1, 2)
        if self._zones is None:
            return np.ones(len(pts), dtype=bool)
        d: np.ndarray = shapely.distance(self._zones, shapely.points(pts))
        clear: np.ndarray = d > radius_m + self.margin_m
        return clear

    def footprint_inside(self, xy: np.ndarray, radius_m: float) -> np.ndarray:
        """True where the footprint disc lies in the field, but for `overhang_m` past the
        bounding box's edges: no point of (bounding box minus field) is closer than radius_m,
        and the box's edge no closer than radius_m - overhang_m (less the tolerance), for
        points inside the box."""
        pts = np.asarray(xy, dtype=float).reshape(-1, 2)
        p = shapely.points(pts)
        ok = np.ones(len(pts), dtype=bool)
        if radius_m - self.overhang_m > self._tol:
            ok &= shapely.distance(self._beyond, p) >= radius_m - self.overhang_m - self._tol
        if self._off_field is not None:
            ok &= shapely.distance(self._off_field, p) >= radius_m - self._tol
        return ok


@dataclass(frozen=True)
class SprayGate:
    """The spray cut-off: zero unless in the field, footprint on the field (see the module
    rules), clear of no-spray zones, tank and link OK."""

    fence: Geofence
    footprint_radius_m: float

    def reasons(
        self,
        positions_m: np.ndarray,
        payload_left: np.ndarray,
        link_ok: Sequence[bool] | np.ndarray | bool = True,
    ) -> list[str]:
        """Per vehicle, the first rule that forbids spraying now ("" where spraying is allowed)."""
        pts = np.asarray(positions_m, dtype=float).reshape(-1, 2)
        r = self.footprint_radius_m
        checks = (
            ("outside_field", self.fence.contains(pts)),
            ("no_spray_zone", self.fence.footprint_clear(pts, r)),
            ("footprint_off_field", self.fence.footprint_inside(pts, r)),
            ("tank_empty", np.asarray(payload_left, dtype=float).reshape(-1) > 0),
            ("link_lost", np.broadcast_to(np.asarray(link_ok, dtype=bool), (len(pts),))),
        )
        out = [""] * len(pts)
        for name, ok in checks:
            for i in np.flatnonzero(~ok):
                out[i] = out[i] or name
        return out

    def allowed(
        self,
        positions_m: np.ndarray,
        payload_left: np.ndarray,
        link_ok: Sequence[bool] | np.ndarray | bool = True,
    ) -> np.ndarray:
        """Boolean per vehicle: may it spray now?"""
        return np.array([not why for why in self.reasons(positions_m, payload_left, link_ok)], dtype=bool)

    def apply(
        self,
        rates: np.ndarray,
        positions_m: np.ndarray,
        payload_left: np.ndarray,
        link_ok: Sequence[bool] | np.ndarray | bool = True,
    ) -> np.ndarray:
        """Rates with every disallowed vehicle's spray set to zero."""
        r = np.asarray(rates, dtype=float).reshape(-1)
        return np.where(self.allowed(positions_m, payload_left, link_ok), r, 0.0)


def link_ok(t_s: float, last_telemetry_s: np.ndarray, timeout_s: float) -> np.ndarray:
    """True for drones whose latest telemetry is at most `timeout_s` old at `t_s`."""
    fresh: np.ndarray = (t_s - np.asarray(last_telemetry_s, dtype=float)) <= timeout_s
    return fresh


def separate(
    points_m: np.ndarray, min_separation_m: float, fence: Geofence | None = None, *, rounds: int = 200
) -> tuple[np.ndarray, list[int], float]:
    """Points (k, 2) pushed apart until every pair is at least `min_separation_m` apart: each
    too-close pair moves symmetrically along the line joining it (coincident points along a
    fixed per-pair direction), then every point is clamped back into the fence, repeated.
    Returns the points, the indices moved, and the smallest pairwise distance reached (below
    the minimum only when the region cannot hold the points that far apart)."""
    p = np.array(points_m, dtype=float).reshape(-1, 2)
    k = len(p)
    start = p.copy()
    if k < 2 or not min_separation_m > 0:
        return p, [], math.inf
    d_min = min_separation_m * (1 + 1e-6)  # aim a little wide: pushes converge from above
    iu, ju = np.triu_indices(k, 1)
    for _ in range(rounds):
        diff = p[ju] - p[iu]
        d = np.hypot(diff[:, 0], diff[:, 1])
        close = d < min_separation_m
        if not close.any():
            break
        push = np.zeros_like(p)
        for a, b, dv, dist in zip(iu[close], ju[close], diff[close], d[close], strict=True):
            if dist > 0:
                u = dv / dist
            else:  # coincident: a direction fixed by the pair, never random
                ang = 2.399963229728653 * (a * k + b)
                u = np.array([math.cos(ang), math.sin(ang)])
            half = 0.5 * (d_min - dist)
            push[a] -= half * u
            push[b] += half * u
        p = p + push
        if fence is not None:
            p, _ = fence.clamp(p)
    diff = p[ju] - p[iu]
    reached = float(np.min(np.hypot(diff[:, 0], diff[:, 1])))
    moved = [int(i) for i in np.flatnonzero(np.any(p != start, axis=1))]
    return p, moved, reached


# how far past its disc the as-applied map may lay a drone's deposit (cropduster.record.as_applied:
# 0.5 m fine cells for the track's points, 0.5 m for the disc's rim, at its default 2 m cells)
LABEL_RIM_M = 1.0


class DoseGuard:
    """The overdose guard: pesticide applied per grid node over the run (density units, model
    amount per model area, deposited with the field model's own footprint), and whether one
    more step of a spray would push any node above `max_dose`.

    With `cap` (the product label's rate, `of_mission`) a spray that would pass the limit is cut
    to the largest rate that keeps every node at it, instead of being refused, and the dose is
    the footprint disc's physical density (rate / (pi r^2)) at each node within the disc's
    radius + `reach_model` (below), what the as-applied map lays with vehicles.spray_pattern
    "disc", so no cell of that map passes the label; `label` says where the limit comes from in
    the interventions."""

    def __init__(
        self,
        grid: Grid,
        max_dose: float,
        radius_model: float,
        cap: bool = False,
        label: str = "",
        rim_model: float = 0.0,
    ) -> None:
        if not max_dose > 0:
            raise ValueError(f"max_dose = {max_dose!r}: must be > 0")
        self.grid = grid
        self.max_dose = float(max_dose)
        self.radius_model = float(radius_model)
        self.dose = np.zeros(grid.shape)
        self.cap = bool(cap)
        self.label = label or f"max_dose {self.max_dose:g}"
        # with `cap`, each disc is counted out to radius + reach: every point of the field has a
        # node within half the grid's diagonal, and `rim_model` more covers the record's own
        # rounding, so no point (and no as-applied cell) holds more than the nodes do
        self.reach_model = math.hypot(grid.hx, grid.hy) / 2 + float(rim_model) if cap else 0.0

    @classmethod
    def of_mission(cls, mission: Any, grid: Callable[[], Grid], radius_model: float) -> DoseGuard | None:
        """The mission's guard: control.max_dose (refusing), and with a [product] its label's
        L/ha as a dose (capping; the lower limit of the two); None when it has neither."""
        from cropduster.config.product import label_dose_model

        given = mission.control.max_dose
        label = label_dose_model(mission.product, mission.field.scale_m)
        if label is None:
            return None if given is None else cls(grid(), float(given), radius_model)
        limit = label if given is None else min(label, float(given))
        text = f"label {mission.product.rate_l_ha:g} L/ha = dose {limit:.4g}"
        rim = LABEL_RIM_M / float(mission.field.scale_m)
        return cls(grid(), limit, radius_model, cap=True, label=text, rim_model=rim)

    def capped(self, positions_model: np.ndarray, rates: np.ndarray, dt: float) -> np.ndarray:
        """Per vehicle (in index order, each seeing the deposits of those before it): the largest
        rate up to `rates[i]` for `dt` (model time) that keeps every node at or below max_dose."""
        pos = np.asarray(positions_model, dtype=float).reshape(-1, 2)
        r = np.array(rates, dtype=float).reshape(-1)
        tentative = self.dose.copy()
        for i in np.flatnonzero(r > 0):
            rows, cols, unit = self._deposit(pos[i], 1.0, dt)
            room = self.max_dose - tentative[rows, cols]
            hit = unit > 0
            most = float(np.min(np.maximum(room[hit], 0.0) / unit[hit])) if np.any(hit) else math.inf
            r[i] = min(r[i], most * (1.0 - 1e-9))
            tentative[rows, cols] += r[i] * unit
        return r

    def _deposit(self, xy_model: np.ndarray, rate: float, dt: float) -> tuple[slice, slice, np.ndarray]:
        """Where one step of this spray deposits and how much: (rows, cols, dose there)."""
        radius = self.radius_model + self.reach_model
        s = Spray(position=(float(xy_model[0]), float(xy_model[1])), rate=rate, radius=radius)
        rows, cols, values = s.patch(self.grid)
        if self.cap and self.radius_model > 0:  # the label: the disc's own density, counted wide
            values = (values > 0) / (math.pi * self.radius_model**2)
        return rows, cols, rate * dt * values

    def allowed(self, positions_model: np.ndarray, rates: np.ndarray, dt: float) -> np.ndarray:
        """Per vehicle (in index order, each seeing the deposits of those before it): may it
        spray `rates[i]` for `dt` (model time) without any node exceeding max_dose? (A deposit
        is never negative, so only the nodes it touches can newly cross the limit.)"""
        pos = np.asarray(positions_model, dtype=float).reshape(-1, 2)
        r = np.asarray(rates, dtype=float).reshape(-1)
        ok = np.ones(len(r), dtype=bool)
        tentative = self.dose.copy()
        peak = float(np.max(tentative))
        for i in np.flatnonzero(r > 0):
            rows, cols, add = self._deposit(pos[i], float(r[i]), dt)
            after = tentative[rows, cols] + add
            if max(peak, float(np.max(after))) > self.max_dose:
                ok[i] = False
            else:
                tentative[rows, cols] = after
                peak = max(peak, float(np.max(after)))
        return ok

    def record(self, positions_model: np.ndarray, rates: np.ndarray, dt: float) -> None:
        """Add what these sprays deposit over dt to the dose map."""
        pos = np.asarray(positions_model, dtype=float).reshape(-1, 2)
        for i, r in enumerate(np.asarray(rates, dtype=float).reshape(-1)):
            if r > 0:
                rows, cols, add = self._deposit(pos[i], float(r), dt)
                self.dose[rows, cols] += add


def pump_off_violations(stream: Iterable[Commands]) -> list[tuple[float, int, str]]:
    """(t_s, vehicle, kind) of every RTL/LAND/failsafe sent while that drone's pump may be on:
    its last commanded rate was > 0 (or is > 0 in the same tick) and no PUMP_OFF precedes the
    event in its tick. An independent check of the event contract over any command log."""
    pumping: dict[int, bool] = {}
    bad = []
    for cmd in stream:
        off_now: set[int] = set()
        for ev in cmd.events:
            if ev.kind == EventKind.PUMP_OFF:
                off_now.add(ev.vehicle)
            elif ev.kind in STOP_KINDS:
                still_on = pumping.get(ev.vehicle, False) and ev.vehicle not in off_now
                if still_on or cmd.rates[ev.vehicle] > 0:
                    bad.append((cmd.t_s, ev.vehicle, ev.kind.value))
        for i, r in enumerate(np.asarray(cmd.rates).reshape(-1)):
            pumping[i] = bool(r > 0)
    return bad


@dataclass
class SafetyLayer:
    """Applies every rule above to a Controller's raw Commands (`filter`), keeping the state the
    rules need: which pumps may be running, which drones were sent home, the applied dose."""

    fence: Geofence
    gate: SprayGate
    to_model: Callable[[np.ndarray], np.ndarray]  # metres (k, 2) -> model units (k, 2)
    dt_model: float
    min_separation_m: float = 0.0
    link_timeout_s: float = 1.0
    dose: DoseGuard | None = None
    _pumping: np.ndarray | None = field(default=None, init=False, repr=False)
    _stopped: set[int] = field(default_factory=set, init=False, repr=False)

    def link_ok(self, t_s: float, obs: Observations) -> np.ndarray:
        """True for drones heard from within the link timeout at t_s."""
        return link_ok(t_s, obs.last_telemetry_s, self.link_timeout_s)

    def goals(self, goals_m: np.ndarray) -> tuple[np.ndarray, list[Clamp]]:
        """Goals clamped into the allowed region."""
        return self.fence.clamp(goals_m)

    def setpoints(self, setpoints_m: np.ndarray) -> tuple[np.ndarray, list[Intervention]]:
        """Setpoints clamped into the allowed region, then separated (clamped again)."""
        sp, clamps = self.fence.clamp(setpoints_m)
        notes = [Intervention("geofence", c.index, f"{c.distance_m:.3g} m") for c in clamps]
        if self.min_separation_m > 0:
            sp, moved, reached = separate(sp, self.min_separation_m, self.fence)
            notes += [
                Intervention(
                    "separation", i, f"min pair {reached:.3g} m" if reached < self.min_separation_m else ""
                )
                for i in moved
            ]
        return sp, notes

    def events(self, events: Sequence[Event], pumping: np.ndarray) -> tuple[list[Event], list[Intervention]]:
        """The events with a PUMP_OFF inserted before any stop of a drone whose pump may run."""
        out: list[Event] = []
        notes: list[Intervention] = []
        off: set[int] = set()
        for ev in events:
            if ev.kind == EventKind.PUMP_OFF:
                off.add(ev.vehicle)
            elif ev.kind in STOP_KINDS and ev.vehicle not in off and pumping[ev.vehicle]:
                out.append(Event(EventKind.PUMP_OFF, ev.vehicle, f"before {ev.kind.value}"))
                notes.append(Intervention("pump_off_before_stop", ev.vehicle, ev.kind.value))
                off.add(ev.vehicle)
            out.append(ev)
        return out, notes

    def rates(
        self, rates: np.ndarray, positions_m: np.ndarray, payload_left: np.ndarray, link: np.ndarray
    ) -> tuple[np.ndarray, list[Intervention]]:
        """Rates with every forbidden spray forced to zero, each cut reported with its rule."""
        r = np.array(rates, dtype=float).reshape(-1)
        why = self.gate.reasons(positions_m, payload_left, link)
        for i in self._stopped:
            why[i] = why[i] or "sent_home"
        notes = []
        for i, reason in enumerate(why):
            if reason and r[i] > 0:
                notes.append(Intervention(reason, i))
            if reason:
                r[i] = 0.0
        if self.dose is not None and self.dose.cap and np.any(r > 0):
            pos_model = self.to_model(positions_m)
            cut = self.dose.capped(pos_model, r, self.dt_model)
            for j in np.flatnonzero(cut < r):
                notes.append(
                    Intervention("label_rate", int(j), f"{r[j]:.4g} -> {cut[j]:.4g}: {self.dose.label}")
                )
            r = cut
            self.dose.record(pos_model, r, self.dt_model)
        elif self.dose is not None and np.any(r > 0):
            pos_model = self.to_model(positions_m)
            ok = self.dose.allowed(pos_model, r, self.dt_model)
            for j in np.flatnonzero(~ok):
                notes.append(Intervention("overdose", int(j), f"max_dose {self.dose.max_dose:g}"))
                r[j] = 0.0
            self.dose.record(pos_model, r, self.dt_model)
        return r, notes

    def filter(self, cmd: Commands, obs: Observations) -> Commands:
        """The commands as they may leave: goals and setpoints clamped and separated, spray cut
        where a rule forbids it, pump off before every stop."""
        n = obs.count
        if self._pumping is None:
            self._pumping = np.zeros(n, dtype=bool)
        raw_rates = np.asarray(cmd.rates, dtype=float).reshape(-1)
        events, notes = self.events(cmd.events, self._pumping | (raw_rates > 0))
        for ev in events:
            if ev.kind in STOP_KINDS:
                self._stopped.add(ev.vehicle)
            elif ev.kind == EventKind.TAKEOFF:
                self._stopped.discard(ev.vehicle)
        goals, _ = self.goals(cmd.goals_m)
        sp, sp_notes = self.setpoints(cmd.setpoints_m)
        rates, rate_notes = self.rates(
            raw_rates, obs.positions_m, obs.payload_left, self.link_ok(cmd.t_s, obs)
        )
        self._pumping = rates > 0
        return replace(
            cmd,
            goals_m=goals,
            setpoints_m=sp,
            rates=rates,
            events=tuple(events),
            interventions=(*cmd.interventions, *notes, *sp_notes, *rate_notes),
        )
