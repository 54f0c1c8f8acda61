"""The controller core: the method, once, with no I/O (shared by simulate, the service, replay).

`Controller(mission).step(t_s, observations) -> Commands` ingests readings into a density source,
recomputes the CVT goals on the goal period (distributed radius state carried across updates),
evaluates the spray law at the drones' measured positions, advances the paper's virtual
second-order vehicles one control period toward their goals (the setpoints), runs the refill
and link state machine, and passes everything through the safety layer (cropduster.safety).

Density sources (one small protocol, `DensitySource`): "readings" is the paper's, the latest raw
reading of every sensor at its position; "model" (the default for new missions) is
cropduster.estimator.filter's estimate, updated every tick with the readings and the sprays released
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
from cropduster.estimator import sampling
from cropduster.controller_io import (
    Commands,
    Event,
    EventKind,
    GoalUpdate,
    Observations,
)
from cropduster.config import Mission
from cropduster.errors import ConfigError
from cropduster.field import Spray
from cropduster.guidance.laws import (
    Dynamics,
    Route,
    SprayContext,
    SprayLaw,
    VehicleState,
    limit_rates,
    make_spray_law,
    route_inside,
)
from cropduster.guidance.lawnmower import Lawnmower, plan_pass
from cropduster.safety import DoseGuard, Geofence, SafetyLayer, SprayGate
from cropduster.estimator.sampling import CoarseSampler
from cropduster.scenario import build_grid, spray_radius_model, sprays_at
from cropduster.sensors import Reading, ReadingBatch

__all__ = ["DensitySource", "ReadingsDensity", "EstimatorDensity", "make_density", "Plan",
           "Phase", "Controller", "make_plan", "law_name", "DRY"]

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
    """The fractional field model's estimate (cropduster.estimator.filter.Estimator, which never sees
    the mission's sources), sampled at the grid nodes inside the field polygon.

    The CVT weighs it on fewer points (`coverage_density`): the node values summed per cell of
    an adaptive quadtree (cropduster.estimator.sampling), split while a cell holds more than
    1 / (`cell_points` x vehicles.count) of the total, and never larger than 1/8 of the drones'
    spacing sqrt(field area / vehicles.count). So each drone's cell is resolved by ~64 points
    or more wherever it is, Lloyd's cost grows with the drones, not with the model grid, and
    the total weight and first moment are the dense nodes' exactly (tests/test_sampling.py)."""

    def __init__(self, mission: Mission, *, cell_points: int = 64) -> None:
        try:
            from cropduster.estimator.filter import Estimator
        except ImportError:
            raise ConfigError("control.estimator", "model",
                              "cropduster.estimator.filter is not installed in this build") from None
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
    """The validated control set-up of a run: law, dynamics and prescribed routes (None for CVT
    motion; the lawnmower's are its pass, cropduster.guidance.lawnmower, whose law sprays on its lanes)."""

    law: SprayLaw
    dynamics: Dynamics
    routes: tuple[Route | None, ...] | None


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
    if isinstance(fn, Lawnmower):
        if ctl.motion == "path":
            raise ConfigError("control.motion", ctl.motion,
                              "the lawnmower law flies its own boustrophedon (use 'cvt')")
        lanes = plan_pass(mission, fn.total)
        return Plan(lanes.law, dyn, lanes.routes)
    if ctl.motion == "path":
        vmax = float(veh.max_speed_m_s)
        if not math.isfinite(vmax):
            raise ConfigError("vehicles.max_speed_m_s", vmax, "must be finite to fly a prescribed path")
        routes = tuple(route_inside(mission.field.polygon, p, vmax, start=veh.initial_m[i])
                       for i, p in enumerate(veh.paths_m))
        return Plan(fn, dyn, routes)
    return Plan(fn, dyn, None)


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
        self.radius_model = spray_radius_model(mission)
        self.max_rate = float(veh.spray_max_rate)
        fence = Geofence(fm.polygon, tuple(fm.no_spray), float(veh.fence_margin_m),
                         float(veh.spray_overhang_m))
        dose = (DoseGuard(build_grid(mission), float(ctl.max_dose), self.radius_model)
                if ctl.max_dose is not None else None)
        self.safety = SafetyLayer(
            fence, SprayGate(fence, float(veh.footprint_radius_m)), self._to_model, self.dt,
            min_separation_m=float(veh.min_separation_m),
            link_timeout_s=float(veh.link_timeout_s), dose=dose)
        cvt = goal == "cvt"  # Lloyd to convergence from the current positions; else one update
        self.coverage = coverage.Coverage(
            distributed=ctl.coverage == "distributed", initial_radius=float(ctl.initial_radius_m),
            delta_r=float(ctl.delta_r_m), region=fm.polygon, rule=ctl.radius_rule,
            max_iter=lloyd_max_iter if cvt else 1, tol=lloyd_tol if cvt else 0.0,
            count=n)
        self.state = VehicleState.at_rest(self.home_m)
        self.goals = self.state.position.copy()
        self.phase = [Phase.FLYING] * n
        self.landed_at = np.full(n, math.nan)
        self._link = np.ones(n, dtype=bool)
        self._joined = np.zeros(n, dtype=bool)  # its link has been up once (before: not lost)
        self._members = np.ones(n, dtype=bool)
        self._start = float(ctl.start_s) / self.ts  # model time
        self._next_goal = self._start
        self._goal_period = float(ctl.goal_period_s) / self.ts
        self._eps = self.dt * 1e-6
        self._sprays: list[Spray] = []
        # a vehicle tracking a reference moving at constant velocity settles lead seconds
        # behind it (kv/kp for 2nd order, 1/kp for 1st): fly the reference that far ahead
        self._lead = (float(veh.kv) if int(veh.order) == 2 else 1.0) / float(veh.kp)
        self._refills = ctl.motion == "cvt" and self.plan.routes is None
        coverage.warm_up()  # the compiled kernels load now, not at the first goal update
        sampling.warm_up()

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
            max_rate=self.max_rate, footprint_radius=self.radius_model)

    # -------------------------------------------------------------- state machine
    def _transitions(self, t_s: float, obs: Observations) -> list[Event]:
        """Link and refill bookkeeping -> ordered events (pump off always before a stop)."""
        events: list[Event] = []
        link = self.safety.link_ok(t_s, obs)
        for i in range(self.n):
            if self._link[i] and not link[i] and self._joined[i]:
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
        was_joined, self._joined = self._joined, self._joined | link
        flying = np.array([p is Phase.FLYING for p in self.phase])
        members = flying & link
        for i in np.flatnonzero(members != self._members):
            kind = EventKind.INCLUDE if members[i] else EventKind.EXCLUDE
            why = (("link lost" if was_joined[i] else "not yet joined") if not link[i]
                   else ("rejoins" if was_joined[i] else "joins") if members[i]
                   else self.phase[i].value)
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
        self._sprays = [s for _, s in sprays_at(self.mission, obs.positions_m, cmd.rates)]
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
