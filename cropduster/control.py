"""The controller core: the method, once, with no I/O (shared by simulate, the service, replay).

`Controller(mission).step(t_s, observations) -> Commands` ingests readings into a density source,
recomputes the CVT goals on the goal period (distributed radius state carried across updates),
evaluates the spray law at the drones' measured positions, advances the paper's virtual
second-order vehicles one control period toward their goals (the setpoints), runs the refill
and link state machine, and passes everything through the safety layer (cropduster.safety).

CVT weights and spray laws read the mission's density source (`control.estimator`,
cropduster.estimator.sources: the latest raw readings, or the field model's estimate).

Per drone refill cycle (cropduster.refills, docs/design.md#refills): FLYING (guided, in the
coverage while its link is up) -> at `vehicles.refill_below` (default 0.15 of the tank) ->
PUMP_OFF, EXCLUDE, guided to the tender (or to its hold point to queue for it), LAND there ->
landed -> after `vehicles.refill_s` on the ground and a full tank -> TAKEOFF -> airborne ->
INCLUDE, FLYING again, its virtual vehicle restarted at its measured position. A mission with
`refill_below = 0` and no `[refill]` keeps the dry-tank cycle: tank dry -> PUMP_OFF, EXCLUDE,
RTL (the autopilot returns home and lands), then the same refill and take-off. A drone silent for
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
from typing import Any

import numpy as np

from cropduster import coverage
from cropduster.config import Mission
from cropduster.controller_io import (
    Commands,
    Event,
    EventKind,
    GoalUpdate,
    Observations,
)
from cropduster.errors import ConfigError
from cropduster.estimator import sampling
from cropduster.estimator.sources import DensitySource, make_density
from cropduster.field import Spray
from cropduster.guidance.dynamics import Dynamics, VehicleState
from cropduster.guidance.lawnmower import Lawnmower, plan_pass
from cropduster.guidance.laws import SprayContext, SprayLaw, limit_rates, make_spray_law
from cropduster.guidance.routes import Route, route_inside
from cropduster.refills import DRY, Phase, RefillCrew
from cropduster.safety import DoseGuard, Geofence, SafetyLayer, SprayGate
from cropduster.scenario import build_grid, spray_radius_model, sprays_at
from cropduster.sensors import Reading, ReadingBatch
from cropduster.weather.aim import WindAim
from cropduster.weather.gate import WindGate

__all__ = ["Plan", "Phase", "Controller", "make_plan", "law_name", "DRY"]


def law_name(law: object) -> str:
    """A law's name for summaries: the registered name, or a callable's own name."""
    return law if isinstance(law, str) else getattr(law, "__name__", type(law).__name__)


# ------------------------------------------------------------------------------ the plan
@dataclass(frozen=True)
class Plan:
    """The validated control set-up of a run: law, dynamics and prescribed routes (None for CVT
    motion; the lawnmower's are its pass, cropduster.guidance.lawnmower, whose law sprays on its lanes)."""

    law: SprayLaw
    dynamics: Dynamics
    routes: tuple[Route | None, ...] | None


def make_plan(
    mission: Mission, law: str | SprayLaw | None = None, law_params: Mapping[str, Any] | None = None
) -> Plan:
    """Build and check everything a run needs from the mission's control section (a law
    override replaces `control.law` and its params); raises ConfigError naming the key path
    (control.params.k, control.law, ...) before anything runs."""
    veh, ctl = mission.vehicles, mission.control
    # the mission's [vehicles] checked these with the dynamics' own rules (guidance.check_gains)
    dyn = Dynamics(
        order=int(veh.order),
        kp=float(veh.kp),
        kv=float(veh.kv),
        max_speed=float(veh.max_speed_m_s),
        max_accel=float(veh.max_accel_m_s2),
    )
    law_spec = law if law is not None else ctl.law
    params = dict(ctl.params or {}) if law is None else {}
    params.update(dict(law_params or {}))
    fn = make_spray_law(law_spec, params, key="control.law", params_key="control.params")
    if isinstance(fn, Lawnmower):
        if ctl.motion == "path":
            raise ConfigError(
                "control.motion", ctl.motion, "the lawnmower law flies its own boustrophedon (use 'cvt')"
            )
        lanes = plan_pass(mission, fn.total)
        return Plan(lanes.law, dyn, lanes.routes)
    if ctl.motion == "path":
        vmax = float(veh.max_speed_m_s)
        if not math.isfinite(vmax):
            raise ConfigError("vehicles.max_speed_m_s", vmax, "must be finite to fly a prescribed path")
        routes = tuple(
            route_inside(mission.field.polygon, p, vmax, start=veh.initial_m[i])
            for i, p in enumerate(veh.paths_m or ())
        )
        return Plan(fn, dyn, routes)
    return Plan(fn, dyn, None)


# ------------------------------------------------------------------------------ the controller
class Controller:
    """The method with no I/O: `step(t_s, observations) -> Commands` (see the module doc)."""

    def __init__(
        self,
        mission: Mission,
        *,
        plan: Plan | None = None,
        density: DensitySource | None = None,
        goal: str = "cvt",
        lloyd_max_iter: int = 200,
        lloyd_tol: float = 1e-6,
        period_s: float | None = None,
    ) -> None:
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
        fence = Geofence(
            fm.polygon, tuple(fm.no_spray), float(veh.fence_margin_m), float(veh.spray_overhang_m)
        )
        dose = DoseGuard.of_mission(mission, lambda: build_grid(mission), self.radius_model)
        self.safety = SafetyLayer(
            fence,
            SprayGate(fence, float(veh.footprint_radius_m)),
            self._to_model,
            self.dt,
            min_separation_m=float(veh.min_separation_m),
            link_timeout_s=float(veh.link_timeout_s),
            dose=dose,
        )
        # the wind: releases aimed upwind of where the deposit should land, the label's limit
        self.aim = WindAim(mission.weather)
        self.wind_gate = WindGate(mission.weather, fence, float(veh.footprint_radius_m))
        cvt = goal == "cvt"  # Lloyd to convergence from the current positions; else one update
        self.coverage = coverage.Coverage(
            distributed=ctl.coverage == "distributed",
            initial_radius=float(ctl.initial_radius_m),
            delta_r=float(ctl.delta_r_m),
            region=fm.polygon,
            rule=ctl.radius_rule,
            max_iter=lloyd_max_iter if cvt else 1,
            tol=lloyd_tol if cvt else 0.0,
            count=n,
        )
        self.state = VehicleState.at_rest(self.home_m)
        self.goals = self.state.position.copy()
        self.crew = RefillCrew(mission, lambda xy: self.safety.goals(xy)[0], self.period_s)
        self._last_rates = np.zeros(n)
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
        """Local metres -> model units, as (k, 2)."""
        return np.asarray(self.mission.field.to_model(xy_m), dtype=float).reshape(-1, 2)

    def _reference(self, tau_s: float, positions: np.ndarray) -> np.ndarray:
        """Each route's reference point tau_s into its flight, flown `_lead` ahead (no route: hold)."""
        return np.array(
            [
                r.position(tau_s + self._lead) if r is not None else positions[i]
                for i, r in enumerate(self.plan.routes or ())
            ]
        )

    def _context(self, t: float, pos_model: np.ndarray, payload: np.ndarray) -> SprayContext:
        """What the spray law may read at model time t: the density at the drones' measured positions."""
        pts_m, vals = self.density.density()
        pts = self._to_model(pts_m)
        return SprayContext(
            t=t,
            dt=self.dt,
            positions=pos_model,
            sensor_positions=pts,
            readings=vals,
            assignment=coverage.nearest(pts, pos_model),
            payload_left=payload.copy(),
            max_rate=self.max_rate,
            footprint_radius=self.radius_model,
        )

    # -------------------------------------------------------------- state machine
    def _transitions(self, t_s: float, obs: Observations) -> list[Event]:
        """Link and refill bookkeeping -> ordered events (pump off always before a stop)."""
        events: list[Event] = []
        link = self.safety.link_ok(t_s, obs)
        for i in range(self.n):
            if self._link[i] and not link[i] and self._joined[i]:
                events.append(Event(EventKind.PUMP_OFF, i, "link lost"))
            elif link[i] and not self._link[i] and self.crew.phase[i] is Phase.FLYING:
                self._restart(i, obs)  # its virtual vehicle restarts where it really is
            if self._refills:
                before = self.crew.phase[i]
                events += self.crew.advance(i, t_s, obs, link, self._last_rates)
                if self.crew.phase[i] is Phase.FLYING and before is not Phase.FLYING:
                    self._restart(i, obs)  # back in the coverage: its virtual vehicle restarts there
        if self._refills:
            events += self.crew.serve(t_s, obs)  # the tender's free slots, once every drone moved
        self._link = link
        was_joined, self._joined = self._joined, self._joined | link
        flying = self.crew.spraying()
        members = flying & link
        for i in np.flatnonzero(members != self._members).tolist():
            kind = EventKind.INCLUDE if members[i] else EventKind.EXCLUDE
            why = (
                ("link lost" if was_joined[i] else "not yet joined")
                if not link[i]
                else self.crew.why.pop(int(i), "rejoins" if was_joined[i] else "joins")
                if members[i]
                else self.crew.why.get(int(i), self.crew.phase[i].value)
            )
            events.append(Event(kind, int(i), why))
        self._members = members
        return events

    @property
    def phase(self) -> list[Phase]:
        """Each drone's phase in the refill cycle (FLYING: in the coverage; cropduster.refills)."""
        return list(self.crew.phase)

    def _restart(self, i: int, obs: Observations) -> None:
        """Restart drone i's virtual vehicle where it really is, moving as it really moves."""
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
        raw = self.wind_gate.apply(self._decide(t_s, obs), obs, self.aim)
        cmd = self.safety.filter(raw, obs)
        moved = np.any(cmd.setpoints_m != raw.setpoints_m, axis=1)
        if moved.any():
            vel = raw.setpoint_velocities_m_s.copy()
            vel[moved] = (cmd.setpoints_m[moved] - self._prev[moved]) / self.period_s
            self.state = VehicleState(cmd.setpoints_m.copy(), vel)
            cmd = replace(cmd, setpoint_velocities_m_s=vel.copy())
        landing = self.aim.landing(obs.positions_m)  # the sprays as the planner predicts they land
        self._sprays = [s for _, s in sprays_at(self.mission, landing, cmd.rates)]
        self._last_rates = np.asarray(cmd.rates, dtype=float).copy()
        return cmd

    def ingest(self, t_s: float, readings: Sequence[Reading] | ReadingBatch) -> None:
        """Bring the density source to t_s: these readings and the sprays released since the
        last tick (step does this first; call it alone for readings after the last command)."""
        self.density.update(t_s, readings, self._sprays)
        self._sprays = []

    def _decide(self, t_s: float, obs: Observations) -> Commands:
        """The tick before the safety layer: density, transitions, goals, rates and setpoints."""
        n = self.n
        t = t_s / self.ts  # model time
        self.aim.update(t_s, obs.wind_m_s)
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
        guided = self.crew.guided()
        spraying = self.crew.spraying()
        rates = np.zeros(n)
        pos_model = self._to_model(self.aim.landing(obs.positions_m))  # the law doses where it lands
        if active:
            pts, _ = self.density.density()
            if len(pts):
                ctx = self._context(t, pos_model, obs.payload_left)
                rates = limit_rates(self.plan.law(ctx), ctx)
            rates[~spraying] = 0.0
        prev = self._prev = self.state.position.copy()
        if active:
            if routes is not None:  # the reference point at the end of this step
                self.goals = self._reference((t + self.dt - self._start) * self.ts, prev)
            nxt = self.plan.dynamics.step(self.state, self.goals, self.period_s)
            hold = ~guided | ~self._link  # not ours to fly, or unreachable: hold
            pos, vel = nxt.position.copy(), nxt.velocity.copy()
            pos[hold], vel[hold] = prev[hold], 0.0
            self.state = VehicleState(pos, vel)
        for i, (sp, v) in self.crew.routed(t_s).items():  # on its way to the station or the queue
            self.state.position[i], self.state.velocity[i] = sp, v
            self.goals[i] = self.crew.target(i)
        for i in np.flatnonzero(~guided).tolist():  # under the autopilot: report where it really is
            self.state.position[i] = obs.positions_m[i]
            self.state.velocity[i] = 0.0
            self.goals[i] = self.crew.target(i)
        cmd = Commands(
            t_s,
            self.goals.copy(),
            self.state.position.copy(),
            self.state.velocity.copy(),
            rates,
            tuple(events),
            (),
            update,
            members.copy(),
            guided,
        )
        return cmd

    def _goal_update(self, t: float, obs: Observations, members: np.ndarray) -> GoalUpdate:
        """New goals for the coverage members (clamped by the safety layer), or the routes' references."""
        pos = obs.positions_m
        if self.plan.routes is None:
            pts, w = self.density.coverage_density()
            goals = self.goals.copy()
            read = np.zeros(self.n, dtype=int)
            if len(pts) and members.any():
                # the coverage places the deposits; the drones release upwind of them
                raw, read = self.coverage.goals(pts, w, self.aim.landing(pos), members)
                clamped, clamps = self.safety.goals(self.aim.release(raw))
                idx = np.flatnonzero(members)
                goals[idx] = clamped
                clamps = [type(c)(int(idx[c.index]), c.requested, c.clamped) for c in clamps]
            else:
                clamps = []
            self.goals = goals
            return GoalUpdate(goals.copy(), tuple(clamps), read)
        self.goals = self._reference((t - self._start) * self.ts, self.state.position)
        return GoalUpdate(self.goals.copy(), (), np.zeros(self.n, dtype=int))
