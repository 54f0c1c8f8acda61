"""The controller core: the method, once, with no I/O (shared by simulate, the service, replay).

`Controller(mission).step(t_s, observations) -> Commands` ingests readings into a density source,
recomputes the CVT goals on the goal period (distributed radius state carried across updates),
evaluates the spray law at the drones' measured positions, advances the paper's virtual
second-order vehicles one control period toward their goals (the setpoints), runs the refill
and link state machine, and passes everything through the safety layer (cropduster.safety).

Density sources (one small protocol, `DensitySource`): "readings" is the paper's, the latest raw
reading of every sensor at its position; "model" (the default for new missions) is
cropduster.estimator's estimate, updated every tick with the readings and the sprays released
since the last tick, and sampled at the grid nodes inside the field. CVT weights and spray laws
read whichever the mission chose (`control.estimator`); the paper missions keep "readings".

Per drone state machine: FLYING (guided, in the coverage while its link is up) -> tank dry ->
PUMP_OFF, EXCLUDE, RTL (the autopilot returns home and lands) -> landed -> after
`vehicles.refill_s` on the ground and a full tank -> TAKEOFF -> airborne -> INCLUDE, FLYING again,
its virtual vehicle restarted at its measured position. A drone silent for
`vehicles.link_timeout_s` leaves the coverage at once (goals are recomputed that tick, so the
others cover its area) and rejoins when its telemetry returns. Refill applies to CVT motion;
prescribed routes and the lawnmower are open loop and keep flying their plan.

Timing: `step(t_s, ...)` decides the spray rate from t_s on and the setpoint one control period
(`period_s`, the mission's model step by default) later, which is where the virtual vehicle is at
the next tick. Units: metres and seconds at the interface; spray laws work in model units.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, replace
from enum import StrEnum
from typing import Any, Protocol

import numpy as np

from cropduster import coverage
from cropduster.commands import (
    Commands,
    Event,
    EventKind,
    GoalUpdate,
    Observations,
)
from cropduster.config import Mission
from cropduster.errors import ConfigError
from cropduster.field import Spray
from cropduster.guidance import (
    Dynamics,
    Route,
    SprayContext,
    SprayLaw,
    VehicleState,
    lawnmower_paths,
    limit_rates,
    make_spray_law,
    route_inside,
)
from cropduster.safety import DoseGuard, Geofence, SafetyLayer, SprayGate
from cropduster.sampling import CoarseSampler
from cropduster.scenario import build_grid
from cropduster.sensors import Reading, ReadingBatch

__all__ = ["DensitySource", "ReadingsDensity", "EstimatorDensity", "make_density", "Plan",
           "Phase", "Controller", "make_plan", "lawnmower_rates", "law_name", "DRY"]

DRY = 1e-9  # a tank at or below this fraction of the payload is empty

def law_name(law: object) -> str:
    return law if isinstance(law, str) else getattr(law, "__name__", type(law).__name__)


# ------------------------------------------------------------------------------ density sources
class DensitySource(Protocol):
    """Where the coverage and the spray laws read the pest density."""

    def update(self, t_s: float, readings: Sequence[Reading],
               sprays: Sequence[Spray] = ()) -> None:
        """Take the readings (and the sprays released since the last update, model units)."""

    def density(self) -> tuple[np.ndarray, np.ndarray]:
        """(points (k, 2) in metres, density at them (k,), model units)."""

    def coverage_density(self) -> tuple[np.ndarray, np.ndarray]:
        """What the CVT weighs: (points (c, 2) in metres, weights (c,)); may be coarser than
        `density()` but keeps its total weight and first moment."""


class ReadingsDensity:
    """The paper's density: the latest reading of every sensor, at the position it reported."""

    def __init__(self) -> None:
        self._index: dict[int | str, int] = {}
        self._ids: tuple[int | str, ...] = ()
        self._pos = np.zeros((0, 2))
        self._val = np.zeros(0)

    def update(self, t_s: float, readings: Sequence[Reading],
               sprays: Sequence[Spray] = ()) -> None:
        if not len(readings):
            return
        if isinstance(readings, ReadingBatch) and readings.sensors == self._ids:
            self._pos, self._val = readings.positions_m, readings.values  # the usual case
            return
        pos, val = self._pos.tolist(), self._val.tolist()
        for r in readings:
            k = self._index.get(r.sensor)
            if k is None:
                self._index[r.sensor] = len(pos)
                pos.append([r.x_m, r.y_m])
                val.append(r.value)
            else:
                pos[k], val[k] = [r.x_m, r.y_m], r.value
        self._ids = tuple(self._index)
        self._pos = np.array(pos, dtype=float).reshape(-1, 2)
        self._val = np.array(val, dtype=float)

    def density(self) -> tuple[np.ndarray, np.ndarray]:
        return self._pos, self._val

    def coverage_density(self) -> tuple[np.ndarray, np.ndarray]:
        return self._pos, self._val  # the sensors themselves, as the paper


class EstimatorDensity:
    """The fractional field model's estimate (cropduster.estimator.Estimator, which never sees
    the mission's sources), sampled at the grid nodes inside the field polygon.

    The CVT weighs it on fewer points (`coverage_density`): the node values summed per cell of
    an adaptive quadtree (cropduster.sampling), split while a cell holds more than
    1 / (`cell_points` x vehicles.count) of the total, and never larger than 1/8 of the drones'
    spacing sqrt(field area / vehicles.count). So each drone's cell is resolved by ~64 points
    or more wherever it is, Lloyd's cost grows with the drones, not with the model grid, and
    the total weight and first moment are the dense nodes' exactly (tests/test_sampling.py)."""

    def __init__(self, mission: Mission, *, cell_points: int = 64) -> None:
        try:
            from cropduster.estimator import Estimator
        except ImportError:
            raise ConfigError("control.estimator", "model",
                              "cropduster.estimator is not installed in this build") from None
        self.estimator = Estimator(mission)
        grid = build_grid(mission)
        xy_model = np.column_stack([np.ravel(grid.x), np.ravel(grid.y)])
        xy = np.asarray(mission.field.to_metres(xy_model), dtype=float)
        self._inside = np.asarray(mission.field.contains_m(xy), dtype=bool)
        self._pts = xy[self._inside]
        cell = min(grid.hx, grid.hy)  # level 0: one node per cell
        n = max(1, int(mission.vehicles.count))
        spacing = math.sqrt(mission.field.polygon.area / n) / float(mission.field.scale_m)
        levels = max(0, int(math.floor(math.log2(spacing / 8.0 / cell))))
        self._coarse = CoarseSampler(
            xy_model[self._inside], cell, levels, origin=(-0.5 * cell, -0.5 * cell),
            max_fraction=1.0 / (cell_points * n))
        self._to_m = mission.field.to_metres  # affine: centroids map to centroids

    def update(self, t_s: float, readings: Sequence[Reading],
               sprays: Sequence[Spray] = ()) -> None:
        batch = readings if isinstance(readings, ReadingBatch) else list(readings)  # arrays kept
        self.estimator.update(t_s, batch, sprays=tuple(sprays))

    def density(self) -> tuple[np.ndarray, np.ndarray]:
        return self._pts, np.ravel(self.estimator.mean)[self._inside]

    def coverage_density(self) -> tuple[np.ndarray, np.ndarray]:
        pts, w = self._coarse.sample(np.ravel(self.estimator.mean)[self._inside])
        return np.asarray(self._to_m(pts), dtype=float).reshape(-1, 2), w


def make_density(mission: Mission) -> DensitySource:
    """The mission's density source (`control.estimator`)."""
    if mission.control.estimator == "readings":
        return ReadingsDensity()
    return EstimatorDensity(mission)


# ------------------------------------------------------------------------------ the plan
@dataclass(frozen=True)
class Plan:
    """The validated control set-up of a run: law, dynamics, prescribed routes (None for CVT
    motion) and, for the lawnmower, each vehicle's uniform rate (model units) on its lanes."""

    law: SprayLaw
    dynamics: Dynamics
    routes: tuple[Route | None, ...] | None
    lane_rates: np.ndarray | None


def _finite_speed(mission: Mission, what: str) -> float:
    v = float(mission.vehicles.max_speed_m_s)
    if not math.isfinite(v):
        raise ConfigError("vehicles.max_speed_m_s", v, f"must be finite to fly {what}")
    return v


def _lawnmower_plan(mission: Mission, total: float, *,
                    limits: bool = True) -> tuple[tuple[Route | None, ...], np.ndarray]:
    """Each vehicle: transit (spray off, max speed) to its lanes, then one pass over them at a
    constant speed chosen so the pass ends at t_end, spraying total / lane time (uniform);
    connections between lanes are routed inside the field at max speed, spray off. A pass that
    cannot fit, or a rate above the pump's cap, is an error (never silently clipped)."""
    fm, veh, ctl = mission.field, mission.vehicles, mission.control
    ts = float(fm.time_scale_s)
    vmax = _finite_speed(mission, "the lawnmower")
    horizon_s = float(mission.run.t_end_s) - float(ctl.start_s)
    cap = float(veh.spray_max_rate) if limits else math.inf
    if limits and total > float(veh.payload):
        raise ConfigError("control.params.total", total,
                          f"more than a tank holds (vehicles.payload = {veh.payload})")
    lanes_all = lawnmower_paths(fm.polygon, float(ctl.swath_m), int(veh.count))
    routes: list[Route | None] = []
    rates = np.zeros(int(veh.count))
    for i, lanes in enumerate(lanes_all):
        if len(lanes) == 0:
            routes.append(None)
            continue
        unit = route_inside(fm.polygon, lanes, 1.0, start=veh.initial_m[i], spray_speed=1.0,
                            lanes=True)
        seg = np.linalg.norm(np.diff(unit.points, axis=0), axis=1)
        lane_len = float(np.sum(seg[unit.spray]))
        left = horizon_s - float(np.sum(seg[~unit.spray])) / vmax
        if left <= 0 or lane_len / vmax > left * (1 + 1e-9):
            need = float(np.sum(seg)) / vmax
            raise ConfigError("run.t_end_s", mission.run.t_end_s,
                              f"vehicle {i}'s lawnmower pass needs {need:.4g} s at "
                              f"vehicles.max_speed_m_s = {vmax:g} after control.start_s, "
                              f"only {horizon_s:.4g} s are left")
        rate = total / (left / ts)
        if rate > cap * (1 + 1e-12):
            raise ConfigError("control.params.total", total,
                              f"releasing it evenly over vehicle {i}'s lanes ({left:.4g} s) "
                              f"needs rate {rate:.4g} > vehicles.spray_max_rate = {cap:g}; "
                              "lower the total or raise the cap")
        routes.append(route_inside(fm.polygon, lanes, vmax, start=veh.initial_m[i],
                                   spray_speed=lane_len / left if lane_len > 0 else vmax,
                                   lanes=True))
        rates[i] = rate
    return tuple(routes), rates


def make_plan(mission: Mission, law: str | SprayLaw | None = None,
              law_params: Mapping[str, Any] | None = None) -> Plan:
    """Build and check everything a run needs from the mission's control section (a law
    override replaces `control.law` and its params); raises ConfigError naming the key path
    (control.params.k, control.law, ...) before anything runs."""
    veh, ctl = mission.vehicles, mission.control
    # the mission's [vehicles] checked these with the dynamics' own rules (guidance.check_gains)
    dyn = Dynamics(order=int(veh.order), kp=float(veh.kp), kv=float(veh.kv),
                   max_speed=float(veh.max_speed_m_s), max_accel=float(veh.max_accel_m_s2))
    law_spec = law if law is not None else ctl.law
    params = dict(ctl.params or {}) if law is None else {}
    params.update(dict(law_params or {}))
    fn = make_spray_law(law_spec, params, key="control.law", params_key="control.params")
    routes: tuple[Route | None, ...] | None = None
    lane_rates = None
    if law_spec == "lawnmower":
        if ctl.motion == "path":
            raise ConfigError("control.motion", ctl.motion,
                              "the lawnmower law flies its own boustrophedon (use 'cvt')")
        total = fn.total if fn.total is not None else float(veh.payload)
        routes, lane_rates = _lawnmower_plan(mission, total)
    elif ctl.motion == "path":
        vmax = _finite_speed(mission, "a prescribed path")
        routes = tuple(route_inside(mission.field.polygon, p, vmax, start=veh.initial_m[i])
                       for i, p in enumerate(veh.paths_m))
    return Plan(fn, dyn, routes, lane_rates)


def lawnmower_rates(mission: Mission, total: float) -> np.ndarray:
    """The uniform rate (model units) each vehicle's lawnmower pass needs to release `total`
    per vehicle by t_end, ignoring the pump cap (to size a fair comparison run)."""
    return _lawnmower_plan(mission, total, limits=False)[1]


# ------------------------------------------------------------------------------ coverage
class _Coverage:
    """Goals from a density: centralized or distributed (radius state carried across goal
    updates, as the paper's R_i, per drone also while it is out of the coverage). `goal="cvt"`
    runs Lloyd to convergence from the current positions; "centroid" takes one update."""

    def __init__(self, mission: Mission, goal: str, max_iter: int, tol: float) -> None:
        ctl = mission.control
        self.region = mission.field.polygon
        self.distributed = ctl.coverage == "distributed"
        self.initial_radius = float(ctl.initial_radius_m)
        self.delta_r = float(ctl.delta_r_m)
        self.rule = ctl.radius_rule
        self.max_iter = max_iter if goal == "cvt" else 1
        self.tol = tol if goal == "cvt" else 0.0
        n = int(mission.vehicles.count)
        self.state = coverage.RadiusState.initial(n, self.initial_radius)
        self._started = False

    def goals(self, points_m: np.ndarray, weights: np.ndarray, positions_m: np.ndarray,
              members: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Goals of the member drones (k, 2) and the points each read (n,: 0 for the others)."""
        w = np.maximum(weights, 0.0)
        n = len(positions_m)
        read = np.zeros(n, dtype=int)
        idx = np.flatnonzero(members)
        gens = positions_m[idx]
        if self.distributed:
            every = len(idx) == n
            st = None if not self._started and every else coverage.RadiusState(
                self.state.radius[idx], self.state.unchanged[idx])
            res = coverage.distributed_lloyd(
                points_m, w, gens, initial_radius=self.initial_radius,
                delta_r=self.delta_r, region=self.region, state=st, tol=self.tol,
                max_iter=self.max_iter, rule=self.rule, cells=False)
            radius, unchanged = self.state.radius.copy(), self.state.unchanged.copy()
            radius[idx], unchanged[idx] = res.state.radius, res.state.unchanged
            self.state = coverage.RadiusState(radius, unchanged)
            self._started = True
            read[idx] = res.sensors_read
            return np.array(res.generators, dtype=float), read
        res = coverage.lloyd(points_m, w, gens, region=self.region, tol=self.tol,
                             max_iter=self.max_iter, cells=False)
        # the same count as the distributed variant: every drone reads every point in every
        # Lloyd iteration
        read[idx] = len(points_m) * max(res.iterations, 1)
        return np.array(res.generators, dtype=float), read


# ------------------------------------------------------------------------------ the controller
class Phase(StrEnum):
    FLYING = "flying"
    RETURNING = "returning"
    LANDED = "landed"
    TAKING_OFF = "taking_off"


class Controller:
    """The method with no I/O: `step(t_s, observations) -> Commands` (see the module doc)."""

    def __init__(self, mission: Mission, *, plan: Plan | None = None,
                 density: DensitySource | None = None, goal: str = "cvt",
                 lloyd_max_iter: int = 200, lloyd_tol: float = 1e-6,
                 period_s: float | None = None) -> None:
        fm, veh, ctl = mission.field, mission.vehicles, mission.control
        self.mission = mission
        self.plan = plan if plan is not None else make_plan(mission)
        self.density = density if density is not None else make_density(mission)
        self.n = n = int(veh.count)
        self.ts = float(fm.time_scale_s)
        self.dt = float(mission.model.dt)  # model time
        self.period_s = float(period_s) if period_s is not None else self.dt * self.ts
        self.home_m = np.asarray(veh.initial_m, dtype=float).reshape(n, 2)
        self.payload_full = float(veh.payload)
        self.refill_s = float(veh.refill_s)
        self.radius_model = float(veh.footprint_radius_m) / float(fm.scale_m)
        self.max_rate = float(veh.spray_max_rate)
        fence = Geofence(fm.polygon, tuple(fm.no_spray), float(veh.fence_margin_m))
        dose = (DoseGuard(build_grid(mission), float(ctl.max_dose), self.radius_model)
                if ctl.max_dose is not None else None)
        self.safety = SafetyLayer(
            fence, SprayGate(fence, float(veh.footprint_radius_m)), self._to_model, self.dt,
            min_separation_m=float(veh.min_separation_m),
            link_timeout_s=float(veh.link_timeout_s), dose=dose)
        self.coverage = _Coverage(mission, goal, lloyd_max_iter, lloyd_tol)
        self.state = VehicleState.at_rest(self.home_m)
        self.goals = self.state.position.copy()
        self.phase = [Phase.FLYING] * n
        self.landed_at = np.full(n, math.nan)
        self._link = np.ones(n, dtype=bool)
        self._members = np.ones(n, dtype=bool)
        self._start = float(ctl.start_s) / self.ts  # model time
        self._next_goal = self._start
        self._goal_period = float(ctl.goal_period_s) / self.ts
        self._eps = self.dt * 1e-6
        self._sprays: list[Spray] = []
        self._extras: dict[str, Any] = {}
        # a vehicle tracking a reference moving at constant velocity settles lead seconds
        # behind it (kv/kp for 2nd order, 1/kp for 1st): fly the reference that far ahead
        self._lead = (float(veh.kv) if int(veh.order) == 2 else 1.0) / float(veh.kp)
        self._refills = ctl.motion == "cvt" and self.plan.routes is None

    # -------------------------------------------------------------- helpers
    def _to_model(self, xy_m: np.ndarray) -> np.ndarray:
        return np.asarray(self.mission.field.to_model(xy_m), dtype=float).reshape(-1, 2)

    def _reference(self, tau_s: float, positions: np.ndarray) -> np.ndarray:
        return np.array([r.position(tau_s + self._lead) if r is not None else positions[i]
                         for i, r in enumerate(self.plan.routes)])

    def _context(self, t: float, pos_model: np.ndarray, payload: np.ndarray) -> SprayContext:
        pts_m, vals = self.density.density()
        pts = self._to_model(pts_m)
        return SprayContext(
            t=t, dt=self.dt, positions=pos_model, sensor_positions=pts, readings=vals,
            assignment=coverage.nearest(pts, pos_model), payload_left=payload.copy(),
            max_rate=self.max_rate, footprint_radius=self.radius_model, extras=self._extras)

    # -------------------------------------------------------------- state machine
    def _transitions(self, t_s: float, obs: Observations) -> list[Event]:
        """Link and refill bookkeeping -> ordered events (pump off always before a stop)."""
        events: list[Event] = []
        link = self.safety.link_ok(t_s, obs)
        for i in range(self.n):
            if self._link[i] and not link[i]:
                events.append(Event(EventKind.PUMP_OFF, i, "link lost"))
            elif link[i] and not self._link[i] and self.phase[i] is Phase.FLYING:
                self._restart(i, obs)  # its virtual vehicle restarts where it really is
            ph = self.phase[i]
            if ph is Phase.FLYING and self._refills and link[i] and self.payload_full > 0 \
                    and obs.payload_left[i] <= DRY * self.payload_full:
                events += [Event(EventKind.PUMP_OFF, i, "tank empty"),
                           Event(EventKind.RTL, i, "tank empty: refill at home")]
                self.phase[i] = Phase.RETURNING
            elif ph is Phase.RETURNING and obs.landed[i]:
                self.phase[i] = Phase.LANDED
                self.landed_at[i] = t_s
            elif ph is Phase.LANDED and t_s - self.landed_at[i] >= self.refill_s \
                    and obs.payload_left[i] >= self.payload_full * (1 - DRY) and link[i]:
                events.append(Event(EventKind.TAKEOFF, i, "refilled"))
                self.phase[i] = Phase.TAKING_OFF
            elif ph is Phase.TAKING_OFF and not obs.landed[i]:
                self.phase[i] = Phase.FLYING
                self._restart(i, obs)
        self._link = link
        flying = np.array([p is Phase.FLYING for p in self.phase])
        members = flying & link
        for i in np.flatnonzero(members != self._members):
            kind = EventKind.INCLUDE if members[i] else EventKind.EXCLUDE
            why = "link lost" if not link[i] else ("rejoins" if members[i] else self.phase[i].value)
            events.append(Event(kind, int(i), why))
        self._members = members
        return events

    def _restart(self, i: int, obs: Observations) -> None:
        pos, vel = self.state.position.copy(), self.state.velocity.copy()
        pos[i], vel[i] = obs.positions_m[i], obs.velocities_m_s[i]
        self.state = VehicleState(pos, vel)
        self.goals[i] = obs.positions_m[i]

    # -------------------------------------------------------------- the tick
    def step(self, t_s: float, obs: Observations) -> Commands:
        """One tick at mission time t_s (see the module doc); every command passes through the
        safety layer on its way out. The virtual vehicles adopt the safe setpoints: a clamped
        or separated setpoint is a wall, its velocity is its displacement over the period."""
        if obs.count != self.n:
            raise ValueError(f"observations: {obs.count} drones, the mission has {self.n}")
        raw = self._decide(t_s, obs)
        cmd = self.safety.filter(raw, obs)
        moved = np.any(cmd.setpoints_m != raw.setpoints_m, axis=1)
        if moved.any():
            vel = raw.setpoint_velocities_m_s.copy()
            vel[moved] = (cmd.setpoints_m[moved] - self._prev[moved]) / self.period_s
            self.state = VehicleState(cmd.setpoints_m.copy(), vel)
            cmd = replace(cmd, setpoint_velocities_m_s=vel.copy())
        pos_model = self._to_model(obs.positions_m)
        self._sprays = [Spray(position=(float(pos_model[i, 0]), float(pos_model[i, 1])),
                              rate=float(r), radius=self.radius_model)
                        for i, r in enumerate(cmd.rates) if r > 0]
        return cmd

    def ingest(self, t_s: float, readings: Sequence[Reading]) -> None:
        """Bring the density source to t_s: these readings and the sprays released since the
        last tick (step does this first; call it alone for readings after the last command)."""
        self.density.update(t_s, readings, self._sprays)
        self._sprays = []

    def _decide(self, t_s: float, obs: Observations) -> Commands:
        n = self.n
        t = t_s / self.ts  # model time
        self.ingest(t_s, obs.readings)
        events = self._transitions(t_s, obs)
        members = self._members
        active = t >= self._start - self._eps
        joined = any(e.kind in (EventKind.INCLUDE, EventKind.EXCLUDE) for e in events)
        update = None
        routes = self.plan.routes
        if active and (t >= self._next_goal - self._eps or (joined and routes is None)):
            if t >= self._next_goal - self._eps:
                self._next_goal += self._goal_period
            update = self._goal_update(t, obs, members)
        guided = np.array([p is Phase.FLYING for p in self.phase])
        rates = np.zeros(n)
        pos_model = self._to_model(obs.positions_m)
        if active:
            if self.plan.lane_rates is not None:
                tau = (t - self._start) * self.ts
                self._extras["lawnmower_rate"] = np.array(
                    [self.plan.lane_rates[i] if r is not None and r.spraying(tau) else 0.0
                     for i, r in enumerate(routes)])
            pts, _ = self.density.density()
            if len(pts):
                ctx = self._context(t, pos_model, obs.payload_left)
                rates = limit_rates(self.plan.law(ctx), ctx)
            rates[~guided] = 0.0
        prev = self._prev = self.state.position.copy()
        if active:
            if routes is not None:  # the reference point at the end of this step
                self.goals = self._reference((t + self.dt - self._start) * self.ts, prev)
            nxt = self.plan.dynamics.step(self.state, self.goals, self.period_s)
            hold = ~guided | ~self._link  # not ours to fly, or unreachable: hold
            pos, vel = nxt.position.copy(), nxt.velocity.copy()
            pos[hold], vel[hold] = prev[hold], 0.0
            self.state = VehicleState(pos, vel)
        for i in np.flatnonzero(~guided):  # under the autopilot: report where it really is
            self.state.position[i] = obs.positions_m[i]
            self.state.velocity[i] = 0.0
            self.goals[i] = self.home_m[i]
        cmd = Commands(t_s, self.goals.copy(), self.state.position.copy(),
                       self.state.velocity.copy(), rates, tuple(events), (), update,
                       members.copy(), guided)
        return cmd

    def _goal_update(self, t: float, obs: Observations, members: np.ndarray) -> GoalUpdate:
        pos = obs.positions_m
        if self.plan.routes is None:
            pts, w = self.density.coverage_density()
            goals = self.goals.copy()
            read = np.zeros(self.n, dtype=int)
            if len(pts) and members.any():
                raw, read = self.coverage.goals(pts, w, pos, members)
                clamped, clamps = self.safety.goals(raw)
                idx = np.flatnonzero(members)
                goals[idx] = clamped
                clamps = [type(c)(int(idx[c.index]), c.requested, c.clamped) for c in clamps]
            else:
                clamps = []
            self.goals = goals
            return GoalUpdate(goals.copy(), tuple(clamps), read)
        self.goals = self._reference((t - self._start) * self.ts, self.state.position)
        return GoalUpdate(self.goals.copy(), (), np.zeros(self.n, dtype=int))
