"""The in-process closed loop (the paper's FO-Diff-MAS2D platform): truth field, sensors, drones.

`evolve()` is a generator of step events (pycaputo style) so the planner service can reuse the
loop shape; `simulate()` drains it into a `SimResult`. The controller sees only sensor readings:
the truth `FieldModel` feeds the sensors and takes the drones' sprays as sinks.

Units: vehicles move in local metres and seconds (SI, like the planner and the mission's
`run.t_end`, `control.start_t`, `control.goal_period`, `sensors.period_s`); the field lives in
model units (`model.dt` is model time). Times in events and results are SECONDS. Spray rates
are model amount per model time unit, payloads model amount (the pest a tank can kill), and a
vehicle's payload is debited by what the field model reports as actually removed (`sprayed`);
`released` is what the pump was commanded (rate x dt, >= sprayed: the excess fell where there
was no pest left to kill).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from cropduster.guidance import (
    Dynamics,
    SprayContext,
    SprayLaw,
    VehicleState,
    WaypointPath,
    lawnmower_paths,
    limit_rates,
    make_spray_law,
)
from cropduster.safety import Clamp, Geofence, SprayGate

__all__ = [
    "SimOptions",
    "SampleEvent",
    "GoalEvent",
    "StepEvent",
    "SimResult",
    "evolve",
    "simulate",
]


@dataclass(frozen=True)
class SimOptions:
    """How to run a mission: control on/off, a law override, seed and what to record."""

    control: bool = True
    law: str | SprayLaw | None = None
    law_params: Mapping[str, Any] | None = None
    seed: int | None = None
    snapshot_times: Sequence[float] | None = None
    frames: int = 60
    goal: str = "cvt"
    lloyd_max_iter: int = 200
    lloyd_tol: float = 1e-6

    def __post_init__(self) -> None:
        if self.goal not in ("cvt", "centroid"):
            raise ValueError(f"goal = {self.goal!r}: must be 'cvt' or 'centroid'")


@dataclass(frozen=True)
class SampleEvent:
    """Ground sensors sampled the truth: noisy readings, their sum and the true amount."""

    t: float
    readings: np.ndarray
    total: float
    amount: float


@dataclass(frozen=True)
class GoalEvent:
    """New coverage goals (metres) at a goal update; clamps made by the geofence."""

    t: float
    positions_m: np.ndarray
    goals_m: np.ndarray
    clamps: tuple[Clamp, ...]
    sensors_read: int


@dataclass(frozen=True)
class StepEvent:
    """One field step: vehicle state after it, where and at what rate each vehicle sprayed
    during it (`spray_positions_m`: positions at the start of the step), what was removed."""

    t: float
    positions_m: np.ndarray
    velocities_m_s: np.ndarray
    goals_m: np.ndarray
    rates: np.ndarray
    removed: np.ndarray
    payload_left: np.ndarray
    values: np.ndarray
    spray_positions_m: np.ndarray
    fenced: tuple[int, ...] = ()


Event = SampleEvent | GoalEvent | StepEvent


@dataclass
class SimResult:
    """Everything a run produced; `summary()` is the JSON-able core (`summary.json`)."""

    mission: str
    control: bool
    law: str
    t: np.ndarray
    total: np.ndarray
    amount: np.ndarray
    goal_t: np.ndarray
    positions_m: np.ndarray  # (n_goal_updates, n, 2)
    goals_m: np.ndarray  # (n_goal_updates, n, 2)
    sprayed: np.ndarray
    payload: float
    snapshots: list[tuple[float, np.ndarray, np.ndarray, np.ndarray]]
    frames: list[tuple[float, np.ndarray, np.ndarray, np.ndarray]]
    extent_m: tuple[float, float, float, float]
    clamps: int
    sensors_read: int
    wall_time_s: float
    sensor_positions_m: np.ndarray = field(default_factory=lambda: np.empty((0, 2)))
    released: np.ndarray = field(default_factory=lambda: np.zeros(0))

    @property
    def peak(self) -> float:
        return float(np.max(self.total))

    @property
    def peak_t(self) -> float:
        return float(self.t[int(np.argmax(self.total))])

    @property
    def final(self) -> float:
        return float(self.total[-1])

    def summary(self) -> dict[str, Any]:
        pk = self.peak
        n = self.sprayed.shape[0]
        return {
            "mission": self.mission,
            "control": self.control,
            "law": self.law,
            "t": self.t.tolist(),
            "total": self.total.tolist(),
            "amount": self.amount.tolist(),
            "peak": pk,
            "peak_t": self.peak_t,
            "final": self.final,
            "final_over_peak": self.final / pk if pk > 0 else 0.0,
            "amount_final": float(self.amount[-1]),
            "amount_peak": float(np.max(self.amount)),
            "sprayed": self.sprayed.tolist(),
            "sprayed_total": float(np.sum(self.sprayed)),
            "released": self.released.tolist(),
            "released_total": float(np.sum(self.released)),
            "payload": self.payload,
            "goal_t": self.goal_t.tolist(),
            "vehicles": [
                {
                    "x": self.positions_m[:, i, 0].tolist(),
                    "y": self.positions_m[:, i, 1].tolist(),
                    "gx": self.goals_m[:, i, 0].tolist(),
                    "gy": self.goals_m[:, i, 1].tolist(),
                }
                for i in range(n)
            ],
            "clamps": self.clamps,
            "sensors_read": self.sensors_read,
            "wall_time_s": self.wall_time_s,
        }


# --------------------------------------------------------------------------------------------


class _Coverage:
    """Goal computation from readings: centralized or distributed (radius state carried across
    goal updates, as the paper's R_i). `goal="cvt"` runs Lloyd to convergence from the current
    positions; `goal="centroid"` takes one update (each drone's current cell centroid)."""

    def __init__(self, mission: Any, opts: SimOptions) -> None:
        ctl = mission.control
        self.region = mission.field.polygon
        self.distributed = getattr(ctl, "coverage", "centralized") == "distributed"
        self.initial_radius = float(ctl.initial_radius)
        self.delta_r = float(ctl.delta_r)
        self.max_iter = opts.lloyd_max_iter if opts.goal == "cvt" else 1
        self.tol = opts.lloyd_tol if opts.goal == "cvt" else 0.0
        self.state = None

    def goals(self, points_m: np.ndarray, weights: np.ndarray,
              positions_m: np.ndarray) -> tuple[np.ndarray, int]:
        from cropduster import coverage

        w = np.maximum(weights, 0.0)
        if self.distributed:
            res = coverage.distributed_lloyd(
                points_m, w, positions_m, initial_radius=self.initial_radius,
                delta_r=self.delta_r, region=self.region, state=self.state, tol=self.tol,
                max_iter=self.max_iter, cells=False)
            self.state = res.state
            return np.array(res.generators, dtype=float), int(np.sum(res.sensors_read))
        res = coverage.lloyd(points_m, w, positions_m, region=self.region, tol=self.tol,
                             max_iter=self.max_iter, cells=False)
        # the same count as the distributed variant: every drone reads every sensor in every
        # Lloyd iteration
        reads = len(points_m) * len(positions_m) * max(res.iterations, 1)
        return np.array(res.generators, dtype=float), reads


def _law_name(law: object) -> str:
    return law if isinstance(law, str) else getattr(law, "__name__", type(law).__name__)


def evolve(mission: Any, options: SimOptions = SimOptions()) -> Iterator[Event]:
    """Run the closed loop, yielding a SampleEvent at every sensor sample, a GoalEvent at every
    goal update and a StepEvent after every field step, until mission.run.t_end."""
    from cropduster.scenario import build_field_model

    fm = mission.field
    veh = mission.vehicles
    ctl = mission.control
    scale_m, ts = float(fm.scale_m), float(fm.time_scale_s)
    dt = float(mission.model.dt)
    dt_s = dt * ts
    t_end = float(mission.run.t_end) / ts  # model time from here on
    seed = options.seed if options.seed is not None else int(getattr(mission.run, "seed", 0))
    rng = np.random.default_rng(seed)

    truth = build_field_model(mission)
    sensors_m = np.asarray(mission.sensors.positions_m, dtype=float).reshape(-1, 2)
    sensors_model = np.asarray(fm.to_model(sensors_m), dtype=float).reshape(-1, 2)
    noise = float(mission.sensors.noise_std)
    period = max(float(mission.sensors.period_s) / ts, dt)
    collocated = bool(getattr(mission.sensors, "collocated", False))

    n = int(veh.count)
    state = VehicleState.at_rest(np.asarray(veh.initial_m, dtype=float).reshape(n, 2))
    dyn = Dynamics(order=int(veh.order), kp=float(veh.kp), kv=float(veh.kv),
                   max_speed=float(veh.max_speed_m_s), max_accel=float(veh.max_accel_m_s2))
    fence = Geofence(fm.polygon, tuple(fm.no_spray))
    radius_m = float(veh.footprint_radius_m)
    gate = SprayGate(fence, radius_m)
    radius_model = radius_m / scale_m
    max_rate = float(veh.spray_max_rate)
    payload = np.full(n, float(veh.payload))

    law_spec = options.law if options.law is not None else ctl.law
    params = dict(ctl.params or {}) if options.law is None else {}
    params.update(dict(options.law_params or {}))
    lawnmower = law_spec == "lawnmower"
    extras: dict[str, Any] = {}
    plans: list[_LawnmowerPlan | None] = []
    total = 0.0
    if lawnmower:
        total = float(params.pop("total", veh.payload))
        if not (math.isfinite(total) and total >= 0):
            raise ValueError(f"control.params.total = {total!r}: must be finite and >= 0")
        horizon_s = max(t_end * ts - float(ctl.start_t), dt_s)
        for i, lanes in enumerate(lawnmower_paths(fm.polygon, float(ctl.swath_m), n)):
            plans.append(_LawnmowerPlan.make(state.position[i], lanes,
                                              float(veh.max_speed_m_s), horizon_s)
                         if len(lanes) else None)
        law: SprayLaw = make_spray_law("lawnmower", {})
    else:
        law = make_spray_law(law_spec, params)

    cover = _Coverage(mission, options)
    goals = state.position.copy()
    readings = np.zeros(len(sensors_m))
    t = float(truth.t)
    next_sample = t
    start = float(ctl.start_t) / ts
    next_goal = start
    goal_period = float(ctl.goal_period) / ts
    eps = dt * 1e-6
    control = options.control

    while True:
        if t >= next_sample - eps:
            vals = truth.sample(sensors_model)
            readings = vals + (rng.normal(0.0, noise, vals.shape) if noise > 0 else 0.0)
            next_sample += period
            yield SampleEvent(t * ts, readings.copy(), float(np.sum(readings)),
                              float(truth.amount()))
        if t >= t_end - dt / 2:
            return
        active = control and t >= start - eps
        if active and not lawnmower and t >= next_goal - eps:
            pts, w = sensors_m, readings
            if collocated:
                drone_vals = truth.sample(np.asarray(fm.to_model(state.position)).reshape(-1, 2))
                if noise > 0:
                    drone_vals = drone_vals + rng.normal(0.0, noise, drone_vals.shape)
                pts = np.vstack([sensors_m, state.position])
                w = np.concatenate([readings, drone_vals])
            raw_goals, read = cover.goals(pts, w, state.position)
            goals, clamps = fence.clamp(raw_goals)
            next_goal += goal_period
            yield GoalEvent(t * ts, state.position.copy(), goals.copy(), tuple(clamps), read)

        rates = np.zeros(n)
        if active:
            pos_model = np.asarray(fm.to_model(state.position), dtype=float).reshape(n, 2)
            if lawnmower:
                tau = (t - start) * ts
                extras["lawnmower_rate"] = np.array(
                    [p.rate(tau, total, ts) if p is not None else 0.0 for p in plans])
            ctx = _context(t, dt, pos_model, sensors_model, readings, payload, max_rate,
                           radius_model, extras)
            rates = law(ctx)
            rates = limit_rates(rates, ctx)
            rates = gate.apply(rates, state.position, payload)
        sprays = _sprays(rates, np.asarray(fm.to_model(state.position)).reshape(n, 2),
                         radius_model)
        removed_list = truth.step(sprays=[s for s, _ in sprays])
        removed = np.zeros(n)
        for (_, i), r in zip(sprays, np.asarray(removed_list, dtype=float).reshape(-1),
                             strict=True):
            removed[i] = r
        payload = np.maximum(payload - removed, 0.0)
        sprayed_at = state.position
        fenced: tuple[int, ...] = ()
        if active and lawnmower:
            tau = (float(truth.t) - start) * ts
            pos = np.array([p.position(tau) if p is not None else state.position[i]
                            for i, p in enumerate(plans)])
            vel = (pos - state.position) / dt_s
            state = VehicleState(pos, vel)
            goals = pos.copy()
        elif active:
            prev = state.position
            state = dyn.step(state, goals, dt_s)
            # the virtual vehicle is the setpoint flown: keep it inside the geofence (a straight
            # line to a goal may cut across a non-convex field's notch)
            pos, out = fence.clamp(state.position)
            if out:
                idx = [c.index for c in out]
                vel = state.velocity.copy()
                vel[idx] = (pos[idx] - prev[idx]) / dt_s
                state = VehicleState(pos, vel)
                fenced = tuple(idx)
        t = float(truth.t)
        yield StepEvent(t * ts, state.position, state.velocity, goals, rates, removed,
                        payload.copy(), truth.values, sprayed_at, fenced)


@dataclass(frozen=True)
class _LawnmowerPlan:
    """One vehicle's lawnmower flight: transit (not sprayed) at max speed to its first lane,
    then its lanes at one constant speed <= max speed, chosen so the lanes take the time left
    (one pass spreads the tank evenly, like a planner that sets speed and flow so the tank
    empties at the end of the field); spray rate = total / lane time while on the lanes."""

    transit: WaypointPath
    lanes: WaypointPath

    @classmethod
    def make(cls, start: np.ndarray, lanes: np.ndarray, max_speed: float,
             horizon_s: float) -> _LawnmowerPlan:
        leg = np.vstack([start, lanes[0]])
        d = float(np.linalg.norm(leg[1] - leg[0]))
        fast = max_speed if math.isfinite(max_speed) else max(d / (0.05 * horizon_s), 1e-9)
        transit = WaypointPath(leg, fast)
        length = WaypointPath(lanes, 1.0).length
        left = max(horizon_s - transit.duration, 1e-9)
        speed = min(fast, length / left) if length > 0 else fast
        return cls(transit, WaypointPath(lanes, max(speed, 1e-12)))

    def position(self, tau_s: float) -> np.ndarray:
        if tau_s < self.transit.duration:
            return self.transit.position(tau_s)
        return self.lanes.position(tau_s - self.transit.duration)

    def rate(self, tau_s: float, total: float, time_scale_s: float) -> float:
        """Uniform rate (amount per model time unit) while on the lanes, else 0."""
        on = self.transit.duration <= tau_s < self.transit.duration + self.lanes.duration
        lane_time = self.lanes.duration / time_scale_s
        return total / lane_time if on and lane_time > 0 else 0.0


def _context(t, dt, pos_model, sensors_model, readings, payload, max_rate, radius_model,
             extras) -> SprayContext:
    d = np.sum((sensors_model[:, None, :] - pos_model[None, :, :]) ** 2, axis=2)
    return SprayContext(
        t=t, dt=dt, positions=pos_model, sensor_positions=sensors_model, readings=readings,
        assignment=np.argmin(d, axis=1), payload_left=payload.copy(), max_rate=max_rate,
        footprint_radius=radius_model, extras=extras,
    )


def _sprays(rates: np.ndarray, pos_model: np.ndarray, radius_model: float) -> list:
    from cropduster.field import Spray

    return [
        (Spray(position=(float(pos_model[i, 0]), float(pos_model[i, 1])), rate=float(rates[i]),
               radius=radius_model), i)
        for i in range(len(rates))
        if rates[i] > 0
    ]


def simulate(
    mission: Any,
    options: SimOptions = SimOptions(),
    progress: Callable[[float], None] | None = None,
) -> SimResult:
    """Drain `evolve` into a SimResult (sample series, goal history, snapshots, gif frames)."""
    t0 = time.perf_counter()
    t_end = float(mission.run.t_end)  # seconds, like every event time
    snap_times = list(options.snapshot_times if options.snapshot_times is not None
                      else [t_end * f for f in (1 / 6, 2 / 6, 3 / 6, 4 / 6, 5 / 6, 5.5 / 6)])
    frame_times = list(np.linspace(0.0, t_end, max(options.frames, 0) + 1)[1:]) \
        if options.frames else []
    dt = float(mission.model.dt) * float(mission.field.time_scale_s)
    ts, tot, am = [], [], []
    gt, gpos, ggoal = [], [], []
    snaps, frames = [], []
    sprayed = np.zeros(int(mission.vehicles.count))
    released = np.zeros_like(sprayed)
    dt_model = float(mission.model.dt)
    clamps = 0
    read = 0
    goals_now = np.asarray(mission.vehicles.initial_m, dtype=float).reshape(-1, 2)
    for ev in evolve(mission, options):
        if isinstance(ev, SampleEvent):
            ts.append(ev.t)
            tot.append(ev.total)
            am.append(ev.amount)
        elif isinstance(ev, GoalEvent):
            gt.append(ev.t)
            gpos.append(ev.positions_m)
            ggoal.append(ev.goals_m)
            goals_now = ev.goals_m
            clamps += len(ev.clamps)
            read += ev.sensors_read
        else:
            sprayed += ev.removed
            released += ev.rates * dt_model
            goals_now = ev.goals_m
            clamps += len(ev.fenced)
            while snap_times and ev.t >= snap_times[0] - dt / 2:
                snaps.append((ev.t, ev.values.copy(), ev.positions_m.copy(), goals_now.copy()))
                snap_times.pop(0)
            while frame_times and ev.t >= frame_times[0] - dt / 2:
                frames.append((ev.t, ev.values.copy(), ev.positions_m.copy(), goals_now.copy()))
                frame_times.pop(0)
            if progress is not None:
                progress(ev.t)
    n = len(sprayed)
    xmin, ymin, xmax, ymax = mission.field.polygon.bounds
    law = options.law if options.law is not None else mission.control.law
    if not options.control:
        law = "none"
    return SimResult(
        mission=str(mission.name),
        control=options.control,
        law=_law_name(law),
        t=np.array(ts),
        total=np.array(tot),
        amount=np.array(am),
        goal_t=np.array(gt),
        positions_m=np.array(gpos).reshape(-1, n, 2),
        goals_m=np.array(ggoal).reshape(-1, n, 2),
        sprayed=sprayed,
        payload=float(mission.vehicles.payload),
        released=released,
        snapshots=snaps,
        frames=frames,
        extent_m=(xmin, xmax, ymin, ymax),
        clamps=clamps,
        sensors_read=read,
        wall_time_s=time.perf_counter() - t0,
        sensor_positions_m=np.asarray(mission.sensors.positions_m, dtype=float).reshape(-1, 2),
    )
