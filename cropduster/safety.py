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
  r around the vehicle, grown by the gate's lead for real drones: `SprayGate`) stays farther than
  r + margin from every no-spray zone, the disc lies inside the field polygon, the vehicle has
  not been sent home (RTL/LAND/failsafe until its next takeoff), and the dose it would add
  keeps every grid node at or below `control.max_dose` (the overdose guard,
  cropduster/dose_guard.py). The disc may hang past the field's bounding-box edges by `overhang_m`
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
from cropduster.dose_guard import LABEL_RIM_M, DoseGuard

ENCODING_GUARD_M = 0.02  # > the 0.8 cm a degE7 (1e-7 degree) rounding can move a point
# From the position a tick judges to the pump's stop by the next command, beyond the tick itself:
# the position's age (telemetry at 5 Hz, 0.2 s) and the command's way to the pump (0.1 s)
PUMP_LATENCY_S = 0.3

__all__ = [
    "ENCODING_GUARD_M",
    "LABEL_RIM_M",
    "PUMP_LATENCY_S",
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
    rules), clear of no-spray zones, tank and link OK.

    `lead_m` grows the footprint it judges: a pump commanded now runs until the next command
    reaches it, while the drone flies on, so a real vehicle's gate (`for_vehicles`) takes
    max_speed x (tick + PUMP_LATENCY_S) + LABEL_RIM_M (the as-applied map's rounding), and
    nothing the map shows lands past the field's edge or in a no-spray margin
    (docs/reference.md#the-pump-and-the-vehicles-own-state). 0 for `simulate`'s model steps."""

    fence: Geofence
    footprint_radius_m: float
    lead_m: float = 0.0

    @classmethod
    def for_vehicles(cls, gate: SprayGate, max_speed_m_s: float, period_s: float) -> SprayGate:
        """`gate` for drones flying at up to `max_speed_m_s` under a tick of `period_s` mission s."""
        lead = float(max_speed_m_s) * (float(period_s) + PUMP_LATENCY_S) + LABEL_RIM_M
        return cls(gate.fence, gate.footprint_radius_m, lead)

    def reasons(
        self,
        positions_m: np.ndarray,
        payload_left: np.ndarray,
        link_ok: Sequence[bool] | np.ndarray | bool = True,
    ) -> list[str]:
        """Per vehicle, the first rule that forbids spraying now ("" where spraying is allowed)."""
        pts = np.asarray(positions_m, dtype=float).reshape(-1, 2)
        r = self.footprint_radius_m + self.lead_m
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

    def for_vehicles(self, max_speed_m_s: float, period_s: float, time_scale_s: float) -> None:
        """Rules for real drones, whose pumps run until the next command arrives: the gate's
        lead (`SprayGate.for_vehicles`), and the label counted from what the pumps gave, a new
        rate judged for a tick plus PUMP_LATENCY_S (`DoseGuard.measure`)."""
        self.gate = SprayGate.for_vehicles(self.gate, max_speed_m_s, period_s)
        if self.dose is not None and self.dose.cap:
            self.dose.measure((float(period_s) + PUMP_LATENCY_S) / float(time_scale_s))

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
            dwell = self.dose.dwell_model if self.dose.measured else self.dt_model
            cut = self.dose.capped(pos_model, r, dwell)
            for j in np.flatnonzero(cut < r):
                notes.append(
                    Intervention("label_rate", int(j), f"{r[j]:.4g} -> {cut[j]:.4g}: {self.dose.label}")
                )
            r = cut
            if not self.dose.measured:  # measured: the service lays what the pumps gave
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
