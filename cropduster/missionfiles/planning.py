"""Pre-planned missions from the closed loop: run `cropduster.simulation.closed_loop` (CVT, or the lawnmower
baseline) once, then turn each drone's simulated flight into AUTO missions.

Per drone:
1. Spray rates are quantised to the PWM steps the mission file can say (`plan.pwm_step`); a
   step whose straight segment would spray outside the field or within the footprint radius of
   a no-spray zone is switched off (counted in `safety_offs`); nothing beyond the payload.
2. The flight is cut at every spray change and at every sortie break: at each refill the
   closed loop's crew made (cropduster.refills: the sortie ends landed at the drone's station,
   the next takes off from it; `cropduster.missionfiles.refill_plan`) and, within a fill, when
   the tank (`plan.tank`) would run dry. Then each piece is simplified by the time-synchronous
   Douglas-Peucker rule (Meratnia & de By 2004): a vertex is dropped only if, at every
   simulated time, the simplified flight (linear in time between kept vertices) is within
   `plan.tolerance_m` of the simulated position, and a spray-on segment stays spray-safe.
   Every spray-change point is a vertex.
3. Spray-off legs that would enter a no-spray zone (the exclusion fence) are re-routed around
   it (shortest path inside the field minus the zones grown by `plan.fence_margin_m`).
4. Items (`cropduster.missionfiles.schedule`): the pump off, NAV_TAKEOFF, then for each segment
   the spray command when the level changes (DO_SET_SERVO PWM, or DO_SPRAYER on/off),
   DO_CHANGE_SPEED when the speed that keeps the schedule changes, NAV_WAYPOINT (hold p1
   whole seconds when early); the pump off, then RTL, or NAV_LAND at the station when a refill
   follows. The schedule starts `plan.takeoff_s`
   after MISSION_START and times each leg by ArduCopter's measured waypoint model (S-curve
   legs, reached at the point); each leg's PWM releases the simulated amount over the flown
   time. The sorties keep those flown times and levels.
   Fence: the field grown by fence_margin_m (inclusion) and the no-spray zones (exclusion);
   rally point at home.

The prediction replays the planned flights as AUTO flies them (positions linear in time between
the modelled vertex times, the written levels) on the mission's truth field model, the same
model `cropduster simulate` uses, each sortie from its start on the mission clock: the first at
0, one after a station refill when the closed loop's drone took off again (its trip, queue and
`refill_s` included), one after a tank break when it reaches its first point (no refill gap).
A sortie's times are seconds from its own MISSION_START; the first's is the simulation's t = 0."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import replace

import numpy as np
import shapely
from shapely.geometry import LineString, Point, Polygon
from shapely.ops import nearest_points

from cropduster.config import Mission
from cropduster.config.refill import station_points
from cropduster.coverage import voronoi_cells
from cropduster.errors import ConfigError
from cropduster.geo import GeoOrigin
from cropduster.guidance.lawnmower import equal_pesticide
from cropduster.guidance.routes import inside_path
from cropduster.missionfiles.items import DroneMission, FencePolygon
from cropduster.missionfiles.plan_types import Flight, Plan, Sortie
from cropduster.missionfiles.prediction import predict
from cropduster.missionfiles.refill_plan import Visit, VisitLog, fill_spans, per_fill_release
from cropduster.missionfiles.schedule import release, sortie_items
from cropduster.simulation.closed_loop import GoalEvent, SampleEvent, SimOptions, StepEvent, evolve

__all__ = [
    "PATTERNS",
    "Flight",
    "Sortie",
    "Plan",
    "field_origin",
    "plan_mission",
    "predict",
    "lawnmower_mission",
]

PATTERNS = ("cvt", "lawnmower")


# ------------------------------------------------------------------------------ the simulation


def lawnmower_mission(mission: Mission, per_vehicle_total: float) -> Mission:
    """`mission` as the lawnmower baseline releasing `per_vehicle_total` per drone (the pump cap
    raised to exactly the uniform rate that needs, `cropduster.guidance.lawnmower.equal_pesticide`; a
    total above the payload is carried in sorties of one tank, `plan.tank`, each)."""
    per = float(per_vehicle_total)
    payload = float(mission.vehicles.payload)
    # the lanes and their rates are fixed: no density reaches a command, so the cheap density
    # source flies the same pass (the fractional-model estimator cost ~30 s a plan for nothing)
    also: dict[str, dict] = {"control": {"estimator": "readings"}}
    if per > payload:  # more than a tank: several sorties of one tank each
        tank = mission.plan.tank if mission.plan.tank is not None else payload
        also |= {"vehicles": {"payload": per}, "plan": {"tank": float(tank)}}
    return equal_pesticide(mission, per, also=also)


def _run(mission: Mission, options: SimOptions):
    """Simulated flight arrays: times (K+1,), positions (K+1, n, 2), rates (K, n) per step,
    first goals, the truth amount at the last sample and each drone's station refills."""
    n = int(mission.vehicles.count)
    ts, pos, rates = [0.0], [np.asarray(mission.vehicles.initial_m, dtype=float).reshape(n, 2)], []
    first_goals, amount = None, math.nan
    log = VisitLog(n)
    for ev in evolve(mission, options):
        if isinstance(ev, StepEvent):
            pos[-1] = ev.spray_positions_m  # where it was while it sprayed (start of the step)
            ts.append(ev.t)
            pos.append(ev.positions_m)
            rates.append(ev.rates)
            log.step(len(rates), ev.actions, ev.refill_queue_s)
        elif isinstance(ev, GoalEvent) and first_goals is None:
            first_goals = ev.goals_m
        elif isinstance(ev, SampleEvent):
            amount = ev.amount
    if first_goals is None:
        first_goals = pos[0]
    return np.array(ts), np.array(pos), np.array(rates).reshape(-1, n), first_goals, amount, log.visits


# ------------------------------------------------------------------------------ geometry


class _SprayCheck:
    """Is a straight spray-on segment safe: inside the field, its footprint (radius r) on the
    field and clear of every no-spray zone (as the simulator's SprayGate, along the segment)."""

    def __init__(self, mission: Mission) -> None:
        f = mission.field
        self.field = f.polygon.buffer(1e-6)
        self.radius = float(mission.vehicles.footprint_radius_m)
        self.zones = shapely.union_all(list(f.no_spray)) if f.no_spray else None
        off = shapely.box(*f.polygon.bounds).difference(f.polygon)  # as safety.Geofence's gate
        self.off_field = None if off.is_empty or off.area == 0 else off
        for g in (self.field, self.zones, self.off_field):
            if g is not None:
                shapely.prepare(g)

    def ok(self, a: np.ndarray, b: np.ndarray) -> np.ndarray:
        """Per segment a[k] -> b[k] (k, 2): True when spraying along it is allowed."""
        lines = shapely.linestrings(np.stack([a, b + 1e-9 * (a == b)], axis=1))
        good = shapely.covers(self.field, lines)
        if self.zones is not None:
            good &= shapely.distance(self.zones, lines) > self.radius
        if self.off_field is not None:
            good &= shapely.distance(self.off_field, lines) >= self.radius - 1e-6
        return good


def _simplify(t: np.ndarray, xy: np.ndarray, tol: float, check) -> list[int]:
    """Indices kept by time-synchronous Douglas-Peucker (ends always kept); `check(a, b)` may
    refuse a long segment (then it is split at its worst point as well)."""
    keep = {0, len(t) - 1}
    stack = [(0, len(t) - 1)]
    while stack:
        a, b = stack.pop()
        if b - a < 2:
            continue
        f = (t[a + 1 : b] - t[a]) / (t[b] - t[a])
        d = np.linalg.norm(xy[a + 1 : b] - (xy[a] + f[:, None] * (xy[b] - xy[a])), axis=1)
        j = int(np.argmax(d))
        if d[j] > tol or not check(a, b):
            m = a + 1 + (j if d[j] > 0 else (b - a) // 2 - 1)
            keep.add(m)
            stack += [(a, m), (m, b)]
    return sorted(keep)


def _flyable(mission: Mission) -> Polygon | None:
    """Where a spray-off leg may go: the field minus the no-spray zones grown by the margin."""
    f = mission.field
    if not f.no_spray:
        return None
    grown = shapely.union_all([z.buffer(mission.plan.fence_margin_m) for z in f.no_spray])
    area = f.polygon.difference(grown)
    if not isinstance(area, Polygon):
        raise ConfigError(
            "field.no_spray",
            len(f.no_spray),
            f"the zones grown by plan.fence_margin_m = {mission.plan.fence_margin_m} m "
            "split the field: no route joins its parts",
        )
    return area


def _avoid_zones(s: Sortie, area: Polygon | None) -> Sortie:
    """Spray-off vertices inside the grown zones moved to the nearest flyable point; spray-off
    legs crossing them replaced by the shortest path around (same start and end times)."""
    if area is None:
        return s
    shapely.prepare(area)
    xy = s.xy_m.copy()
    out_pts = ~shapely.covers(area, shapely.points(xy))
    for k in np.flatnonzero(out_pts).tolist():
        q = nearest_points(area.buffer(-1e-6), Point(xy[k]))[0]
        xy[k] = (q.x, q.y)
    t_out, xy_out, lv_out = [s.t_s[0]], [xy[0]], []
    for k in range(len(s.level)):
        a, b = xy[k], xy[k + 1]
        leg = np.vstack([a, b])
        if s.level[k] == 0 and not area.buffer(1e-6).covers(LineString(leg + [[0, 0], [1e-9, 0]])):
            try:
                leg = inside_path(area, a, b)
            except ConfigError:  # no path inside the area
                leg = np.vstack([a, b])
        seg = np.linalg.norm(np.diff(leg, axis=0), axis=1)
        frac = np.cumsum(seg) / seg.sum() if seg.sum() > 0 else np.linspace(1, 1, len(seg))
        t0, t1 = s.t_s[k], s.t_s[k + 1]
        for j in range(1, len(leg)):
            t_out.append(t0 + (t1 - t0) * frac[j - 1])
            xy_out.append(leg[j])
            lv_out.append(s.level[k])
    return Sortie(np.array(t_out), np.array(xy_out), np.array(lv_out, dtype=int))


# ------------------------------------------------------------------------------ planning


def field_origin(mission: Mission) -> GeoOrigin:
    """The field's WGS84 origin, which every written mission needs (its items are lat/lon)."""
    origin = mission.field.origin
    if origin is None:
        raise ConfigError("field.origin", None, "is required to write missions (lat/lon)")
    return origin


def _levels(mission: Mission) -> int:
    """How many PWM steps of [plan] pwm_step span pwm_off..pwm_full."""
    p = mission.plan
    return max(1, round((p.pwm_full - p.pwm_off) / p.pwm_step))


def _quantise(rates: np.ndarray, mission: Mission, levels: int) -> np.ndarray:
    """Spray rates as whole PWM steps (0..levels) of the pump range."""
    cap = float(mission.vehicles.spray_max_rate)
    if cap <= 0:
        return np.zeros(len(rates), dtype=int)
    if mission.plan.spray == "sprayer":  # on/off: the pump's own rate, assumed full
        return np.where(rates > 0, levels, 0)
    return np.clip(np.rint(rates / cap * levels), 0, levels).astype(int)


def _flight(
    i: int,
    t: np.ndarray,
    xy: np.ndarray,
    rates: np.ndarray,
    mission: Mission,
    check: _SprayCheck,
    area: Polygon | None,
    levels: int,
    visits: Sequence[Visit] = (),
    station_m: np.ndarray | None = None,
) -> Flight:
    """Drone i's simulated flight as sorties of simplified, quantised legs, cut at its station
    refills (`visits`, landing at `station_m`) and at its tank within each fill."""
    veh = mission.vehicles
    dt_model = float(mission.model.dt)
    cap = float(veh.spray_max_rate)
    level = _quantise(rates, mission, levels)
    on = np.flatnonzero(level > 0)
    bad = on[~check.ok(xy[on], xy[on + 1])] if len(on) else on
    level[bad] = 0
    visits = list(visits)
    released = per_fill_release(level / levels * cap * dt_model, visits)
    level[released > float(veh.payload) * (1 + 1e-9) + 1e-12] = 0  # never beyond a fill
    flight = Flight(i, xy[0].copy(), [], safety_offs=len(bad), raw_vertices=len(t))
    on = np.flatnonzero(level > 0)
    if len(on) == 0:
        return flight
    last = int(on[-1]) + 1  # nothing after the last spray matters: return then
    t, xy, level = t[: last + 1], xy[: last + 1], level[:last]
    step_release = level / levels * cap * dt_model
    flight.released = float(step_release.sum())
    tank = float(mission.plan.tank if mission.plan.tank is not None else veh.payload)
    for span in fill_spans(visits, last):
        # sortie breaks: before the step that would take this tankful beyond `tank`
        breaks, used = [span.a], 0.0
        for k in range(span.a, span.b):
            r = float(step_release[k])
            if used + r > tank * (1 + 1e-9) and used > 0:
                breaks.append(k)
                used = 0.0
            used += r
        breaks.append(span.b)
        pieces = list(zip(breaks[:-1], breaks[1:], strict=True))
        for j, (a, b) in enumerate(pieces):
            s = _avoid_zones(_piece(a, b, t, xy, level, mission, check), area)
            end = span.to_station and j == len(pieces) - 1
            flight.sorties.append(
                replace(
                    s,
                    from_station=span.from_station and j == 0,
                    land_m=station_m if end else None,
                    queue_s=span.queue_s if end else 0.0,
                )
            )
    return flight


def _piece(
    a: int, b: int, t: np.ndarray, xy: np.ndarray, level: np.ndarray, mission: Mission, check: _SprayCheck
) -> Sortie:
    """Samples a..b of a flight as one sortie: cut at every spray change, each cut simplified."""
    cuts = [a] + [k for k in range(a + 1, b) if level[k] != level[k - 1]] + [b]
    keep: list[int] = []
    for c0, c1 in zip(cuts[:-1], cuts[1:], strict=True):
        spraying = level[c0] > 0

        def seg_ok(p: int, q: int, c0: int = c0, spraying: bool = spraying) -> bool:
            return not spraying or bool(check.ok(xy[c0 + p][None], xy[c0 + q][None])[0])

        idx = _simplify(t[c0 : c1 + 1], xy[c0 : c1 + 1], mission.plan.tolerance_m, seg_ok)
        keep += [c0 + j for j in idx if not keep or c0 + j != keep[-1]]
    return Sortie(t[keep], xy[keep], level[keep[:-1]])


def _fence(mission: Mission) -> list[FencePolygon]:
    """The fence: the field grown by [plan] fence_margin_m, the no-spray zones excluded."""
    f, origin = mission.field, field_origin(mission)
    grown = f.polygon.buffer(mission.plan.fence_margin_m, join_style="mitre")

    def ring(poly: Polygon) -> tuple[tuple[float, float], ...]:
        pts = np.asarray(poly.exterior.coords)[:-1]
        return tuple(origin.to_geodetic(float(x), float(y), 0.0)[:2] for x, y in pts)

    return [FencePolygon(ring(grown), True)] + [FencePolygon(ring(z), False) for z in f.no_spray]


def _build(mission: Mission, pattern: str, opts: SimOptions) -> Plan:
    """Simulate once and turn every drone's flight into missions (no prediction yet)."""
    n = int(mission.vehicles.count)
    t, pos, rates, goals, amount, visits = _run(mission, opts)
    levels = _levels(mission)
    check, area = _SprayCheck(mission), _flyable(mission)
    stations = station_points(mission.refill, np.asarray(mission.vehicles.initial_m, dtype=float))
    flights = [
        _flight(i, t, pos[:, i], rates[:, i], mission, check, area, levels, visits[i], stations[i])
        for i in range(n)
    ]
    origin = field_origin(mission)
    fence = _fence(mission)

    def where(x: float, y: float) -> tuple[float, float]:
        lat, lon, _ = origin.to_geodetic(float(x), float(y), 0.0)
        return lat, lon

    for fl in flights:
        lat, lon, _ = origin.to_geodetic(float(fl.start_m[0]), float(fl.start_m[1]), 0.0)
        home = (lat, lon, float(origin.alt_m))  # the field is flat at the origin's altitude
        flown: list[Sortie] = []
        for k, s in enumerate(fl.sorties):
            start, takeoff_m = 0.0, fl.start_m
            if s.from_station:  # planned from the closed loop's take-off at the station
                start, takeoff_m = float(s.t_s[0]), s.xy_m[0]
            t_local = s.t_s - start
            first = k == 0 or s.from_station
            timed = sortie_items(
                t_local, s.xy_m, s.level, first, takeoff_m, mission, levels, where, land_m=s.land_m
            )
            if not first:  # after a tank break: at its first point when simulated (no refill gap)
                start = float(s.t_s[0] - timed.t_s[0])
            # as AUTO will fly it, from its own MISSION_START at `start` on the mission clock
            flown.append(replace(s, t_s=timed.t_s, level=timed.level, start_s=start))
            tlat, tlon, _ = origin.to_geodetic(float(takeoff_m[0]), float(takeoff_m[1]), 0.0)
            fl.missions.append(
                DroneMission(
                    home=(tlat, tlon, float(origin.alt_m)),
                    items=timed.items,
                    fence=fence,
                    rally=[(home[0], home[1], float(mission.vehicles.altitude_m))],
                    autopilot=mission.plan.autopilot,
                    cruise_speed_m_s=float(mission.vehicles.max_speed_m_s),
                    # ArduPilot's FENCE_MARGIN inside the plan's own (waypoints are that far in)
                    fence_margin_m=max(1.0, min(2.0, 0.5 * float(mission.plan.fence_margin_m))),
                    dose_speed_m_s=timed.dose_speed_m_s,
                )
            )
        fl.sorties = flown
        fl.released = sum(release(s.t_s, s.level, levels, mission) for s in flown)
    cells = voronoi_cells(np.asarray(goals, dtype=float), mission.field.polygon)
    return Plan(
        mission,
        pattern,
        flights,
        cells,
        float(amount),
        float(np.sum(rates) * float(mission.model.dt)),
        levels,
    )


def plan_mission(
    mission: Mission, pattern: str = "cvt", *, total: float | None = None, options: SimOptions | None = None
) -> Plan:
    """Plan every drone's missions and predict their effect.

    pattern "lawnmower" flies the uniform baseline whose team releases `total` (model amount;
    default the team's payload): the lane rate is scaled until what the plan releases, after
    the spray gate switched it off near no-spray zones and field edges, is within 1 % of it
    (at most 6 tries; the closest is kept)."""
    field_origin(mission)
    if pattern not in PATTERNS:
        raise ConfigError("--pattern", pattern, f"must be one of {', '.join(PATTERNS)}")
    opts = options if options is not None else SimOptions(frames=0, snapshot_times=())
    if pattern == "cvt":
        plan = _build(mission, pattern, opts)
    else:
        n = int(mission.vehicles.count)
        team = float(total) if total is not None else n * float(mission.vehicles.payload)
        if not (math.isfinite(team) and team > 0):
            raise ConfigError("--total", total, "must be a positive amount")
        per, best = team / n, None
        for _ in range(6):
            plan = _build(lawnmower_mission(mission, per), pattern, opts)
            released = sum(fl.released for fl in plan.flights)
            miss = abs(released - team)
            if best is None or miss < best[0]:
                best = (miss, plan)
            if released <= 0 or miss <= 0.01 * team:
                break
            per *= team / released
        plan = best[1] if best is not None else plan  # best is set by the first try
    predict(plan)
    return plan
