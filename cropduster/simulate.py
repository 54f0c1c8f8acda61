"""The in-process closed loop (the paper's FO-Diff-MAS2D platform): truth field, sensors, drones.

`evolve()` validates the mission's control set-up (spray law, dynamics, lawnmower or prescribed
paths) at once and returns a generator of step events (pycaputo style) so the planner service can
reuse the loop shape; `simulate()` drains it into a `SimResult`. The controller sees only sensor
readings: the truth `FieldModel` feeds the sensors and takes the drones' sprays as sinks.

Units: vehicles move in local metres and seconds (SI, like the planner and the mission's
`run.t_end`, `control.start_t`, `control.goal_period`, `sensors.period_s`); the field lives in
model units (`model.dt` is model time). Times in events and results are SECONDS. Spray rates
are model amount per model time unit and payloads model amount of pesticide. A vehicle's tank
is charged what it releases (rate x dt: `sprayed`), so it never releases more than its payload;
`killed` is what the field model reports as actually removed (<= sprayed: pesticide that fell
where no pest was left kills nothing).

Motion: `control.motion = "cvt"` flies to the CVT goals; `"path"` flies `vehicles.paths_m` open
loop; the lawnmower law flies its own boustrophedon. Prescribed routes are a reference point
moving along legs kept inside the field, which the vehicle follows through `Dynamics` (speed and
acceleration limits hold), the reference led by the tracking lag (kv/kp) so the vehicle is on
the route on time; every branch's vehicle position is clamped into the geofence. A clamp acts
as a wall: the clamped step's velocity is its displacement over dt (that one step may exceed
the acceleration limit) and the step is reported in `StepEvent.fenced`.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from cropduster import coverage
from cropduster.config import Mission
from cropduster.errors import ConfigError
from cropduster.field import Spray
from cropduster.guidance import (
    Dynamics,
    ParameterError,
    Route,
    SprayContext,
    SprayLaw,
    VehicleState,
    lawnmower_paths,
    limit_rates,
    make_spray_law,
    route_inside,
)
from cropduster.safety import Clamp, Geofence, SprayGate
from cropduster.scenario import build_field_model

__all__ = [
    "SimOptions",
    "SampleEvent",
    "GoalEvent",
    "StepEvent",
    "SimResult",
    "validate",
    "lawnmower_rates",
    "evolve",
    "simulate",
]

# guidance parameter names -> mission key paths (errors are mapped here, at the edge)
_KEYS = {"order": "vehicles.order", "kp": "vehicles.kp", "kv": "vehicles.kv",
         "max_speed": "vehicles.max_speed_m_s", "max_accel": "vehicles.max_accel_m_s2",
         "count": "vehicles.count", "swath": "control.swath_m", "law": "control.law"}


def _mapped(exc: ParameterError, prefix: str | None = None) -> ConfigError:
    key = f"{prefix}.{exc.name}" if prefix else _KEYS.get(exc.name, exc.name)
    return ConfigError(key, exc.value, exc.reason)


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
    """Goals (metres) at a goal update: CVT goals with the geofence's clamps, or the reference
    points of prescribed routes; sensors each vehicle read for them (per vehicle)."""

    t: float
    positions_m: np.ndarray
    goals_m: np.ndarray
    clamps: tuple[Clamp, ...]
    sensors_read: np.ndarray


@dataclass(frozen=True)
class StepEvent:
    """One field step: vehicle state after it, where and at what rate each vehicle sprayed
    during it (`spray_positions_m`: positions at the start of the step), what it killed, the
    tank after it and the truth field (every array is this event's own copy)."""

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
    """Everything a run produced; `summary()` is the JSON-able core (`summary.json`).

    `sprayed` = pesticide released per vehicle (what left its tank), `killed` = pest removed
    per vehicle as the field model reports it, `sensors_read` = sensor reads per vehicle."""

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
    killed: np.ndarray
    payload: float
    snapshots: list[tuple[float, np.ndarray, np.ndarray, np.ndarray]]
    frames: list[tuple[float, np.ndarray, np.ndarray, np.ndarray]]
    extent_m: tuple[float, float, float, float]
    clamps: int
    sensors_read: np.ndarray
    wall_time_s: float
    sensor_positions_m: np.ndarray = field(default_factory=lambda: np.empty((0, 2)))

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
            "killed": self.killed.tolist(),
            "killed_total": float(np.sum(self.killed)),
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
            "sensors_read": self.sensors_read.tolist(),
            "sensors_read_total": int(np.sum(self.sensors_read)),
            "wall_time_s": self.wall_time_s,
        }


# --------------------------------------------------------------------------------------------


class _Coverage:
    """Goal computation from readings: centralized or distributed (radius state carried across
    goal updates, as the paper's R_i). `goal="cvt"` runs Lloyd to convergence from the current
    positions; `goal="centroid"` takes one update (each drone's current cell centroid)."""

    def __init__(self, mission: Mission, opts: SimOptions) -> None:
        ctl = mission.control
        self.region = mission.field.polygon
        self.distributed = ctl.coverage == "distributed"
        self.initial_radius = float(ctl.initial_radius)
        self.delta_r = float(ctl.delta_r)
        self.rule = ctl.radius_rule
        self.max_iter = opts.lloyd_max_iter if opts.goal == "cvt" else 1
        self.tol = opts.lloyd_tol if opts.goal == "cvt" else 0.0
        self.state = None

    def goals(self, points_m: np.ndarray, weights: np.ndarray,
              positions_m: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Goals (n, 2) and the sensors each vehicle read to compute them (n,)."""
        w = np.maximum(weights, 0.0)
        if self.distributed:
            res = coverage.distributed_lloyd(
                points_m, w, positions_m, initial_radius=self.initial_radius,
                delta_r=self.delta_r, region=self.region, state=self.state, tol=self.tol,
                max_iter=self.max_iter, rule=self.rule, cells=False)
            self.state = res.state
            return np.array(res.generators, dtype=float), np.array(res.sensors_read, dtype=int)
        res = coverage.lloyd(points_m, w, positions_m, region=self.region, tol=self.tol,
                             max_iter=self.max_iter, cells=False)
        # the same count as the distributed variant: every drone reads every sensor in every
        # Lloyd iteration
        reads = np.full(len(positions_m), len(points_m) * max(res.iterations, 1), dtype=int)
        return np.array(res.generators, dtype=float), reads


def _law_name(law: object) -> str:
    return law if isinstance(law, str) else getattr(law, "__name__", type(law).__name__)


@dataclass(frozen=True)
class _Plan:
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
    horizon_s = float(mission.run.t_end) - float(ctl.start_t)
    cap = float(veh.spray_max_rate) if limits else math.inf
    if limits and total > float(veh.payload):
        raise ConfigError("control.params.total", total,
                          f"more than a tank holds (vehicles.payload = {veh.payload})")
    try:
        lanes_all = lawnmower_paths(fm.polygon, float(ctl.swath_m), int(veh.count))
    except ParameterError as exc:
        raise _mapped(exc) from None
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
            raise ConfigError("run.t_end", mission.run.t_end,
                              f"vehicle {i}'s lawnmower pass needs {need:.4g} s at "
                              f"vehicles.max_speed_m_s = {vmax:g} after control.start_t, "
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


def _plan(mission: Mission, options: SimOptions) -> _Plan:
    """Build and check everything a run needs from the mission's control section; raises
    ConfigError naming the key path (control.params.k, control.law, ...) before anything runs."""
    veh, ctl = mission.vehicles, mission.control
    try:
        dyn = Dynamics(order=int(veh.order), kp=float(veh.kp), kv=float(veh.kv),
                       max_speed=float(veh.max_speed_m_s), max_accel=float(veh.max_accel_m_s2))
    except ParameterError as exc:
        raise _mapped(exc) from None
    law_spec = options.law if options.law is not None else ctl.law
    params = dict(ctl.params or {}) if options.law is None else {}
    params.update(dict(options.law_params or {}))
    try:
        law = make_spray_law(law_spec, params)
    except ParameterError as exc:
        raise (_mapped(exc) if exc.name == "law" else _mapped(exc, "control.params")) from None
    routes: tuple[Route | None, ...] | None = None
    lane_rates = None
    if law_spec == "lawnmower":
        if ctl.motion == "path":
            raise ConfigError("control.motion", ctl.motion,
                              "the lawnmower law flies its own boustrophedon (use 'cvt')")
        total = law.total if law.total is not None else float(veh.payload)
        routes, lane_rates = _lawnmower_plan(mission, total)
    elif ctl.motion == "path":
        vmax = _finite_speed(mission, "a prescribed path")
        routes = tuple(route_inside(mission.field.polygon, p, vmax, start=veh.initial_m[i])
                       for i, p in enumerate(veh.paths_m))
    return _Plan(law, dyn, routes, lane_rates)


def lawnmower_rates(mission: Mission, total: float) -> np.ndarray:
    """The uniform rate (model units) each vehicle's lawnmower pass needs to release `total`
    per vehicle by t_end, ignoring the pump cap (to size a fair comparison run)."""
    return _lawnmower_plan(mission, total, limits=False)[1]


def validate(mission: Mission, options: SimOptions = SimOptions()) -> None:
    """Check that `mission` can run under `options` (ConfigError naming the key otherwise)."""
    _plan(mission, options)


def evolve(mission: Mission, options: SimOptions = SimOptions()) -> Iterator[Event]:
    """Validate, then return the closed loop as a generator: a SampleEvent at every sensor
    sample, a GoalEvent at every goal update and a StepEvent after every field step, until
    mission.run.t_end. Bad control parameters raise here, before the first step."""
    return _loop(mission, options, _plan(mission, options))


def _loop(mission: Mission, options: SimOptions, plan: _Plan) -> Iterator[Event]:
    fm = mission.field
    veh = mission.vehicles
    ctl = mission.control
    scale_m, ts = float(fm.scale_m), float(fm.time_scale_s)
    dt = float(mission.model.dt)
    dt_s = dt * ts
    t_end = float(mission.run.t_end) / ts  # model time from here on
    seed = options.seed if options.seed is not None else int(mission.run.seed)
    rng = np.random.default_rng(seed)

    truth = build_field_model(mission)
    sensors_m = np.asarray(mission.sensors.positions_m, dtype=float).reshape(-1, 2)
    sensors_model = np.asarray(fm.to_model(sensors_m), dtype=float).reshape(-1, 2)
    noise = float(mission.sensors.noise_std)
    period = max(float(mission.sensors.period_s) / ts, dt)
    collocated = bool(mission.sensors.collocated)

    n = int(veh.count)
    state = VehicleState.at_rest(np.asarray(veh.initial_m, dtype=float).reshape(n, 2))
    dyn = plan.dynamics
    fence = Geofence(fm.polygon, tuple(fm.no_spray))
    radius_m = float(veh.footprint_radius_m)
    gate = SprayGate(fence, radius_m)
    radius_model = radius_m / scale_m
    max_rate = float(veh.spray_max_rate)
    payload = np.full(n, float(veh.payload))
    law, routes = plan.law, plan.routes
    extras: dict[str, Any] = {}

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

    # A vehicle tracking a reference moving at constant velocity settles lead seconds behind it
    # (kv/kp for 2nd order, 1/kp for 1st): fly the reference that far ahead so the vehicle is
    # where the route (and its spray flags) says it is.
    lead = (float(veh.kv) if int(veh.order) == 2 else 1.0) / float(veh.kp)

    def reference(tau_s: float) -> np.ndarray:
        return np.array([r.position(tau_s + lead) if r is not None else state.position[i]
                         for i, r in enumerate(routes)])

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
        if active and t >= next_goal - eps:
            if routes is None:
                pts, w = sensors_m, readings
                if collocated:
                    drone_vals = truth.sample(np.asarray(fm.to_model(state.position)).reshape(-1, 2))
                    if noise > 0:
                        drone_vals = drone_vals + rng.normal(0.0, noise, drone_vals.shape)
                    pts = np.vstack([sensors_m, state.position])
                    w = np.concatenate([readings, drone_vals])
                raw_goals, read = cover.goals(pts, w, state.position)
                goals, clamps = fence.clamp(raw_goals)
            else:
                goals, clamps, read = reference((t - start) * ts), [], np.zeros(n, dtype=int)
            next_goal += goal_period
            yield GoalEvent(t * ts, state.position.copy(), goals.copy(), tuple(clamps), read)

        rates = np.zeros(n)
        if active:
            pos_model = np.asarray(fm.to_model(state.position), dtype=float).reshape(n, 2)
            if plan.lane_rates is not None:
                tau = (t - start) * ts
                extras["lawnmower_rate"] = np.array(
                    [plan.lane_rates[i] if r is not None and r.spraying(tau) else 0.0
                     for i, r in enumerate(routes)])
            ctx = _context(t, dt, pos_model, sensors_model, readings, payload, max_rate,
                           radius_model, extras)
            rates = limit_rates(law(ctx), ctx)
            rates = gate.apply(rates, state.position, payload)
        sprays = _sprays(rates, np.asarray(fm.to_model(state.position)).reshape(n, 2),
                         radius_model)
        removed_list = truth.step(sprays=[s for s, _ in sprays])
        removed = np.zeros(n)
        for (_, i), r in zip(sprays, np.asarray(removed_list, dtype=float).reshape(-1),
                             strict=True):
            removed[i] = r
        payload = np.maximum(payload - rates * dt, 0.0)  # the tank pays for what it released
        sprayed_at = state.position.copy()
        fenced: tuple[int, ...] = ()
        if active:
            if routes is not None:  # the reference point at the end of this step
                goals = reference((float(truth.t) - start) * ts)
            prev = state.position
            state = dyn.step(state, goals, dt_s)
            # the virtual vehicle is the setpoint flown: keep it inside the geofence (a straight
            # line to a goal may cut across a non-convex field's notch, a route's corner may be
            # overshot)
            pos, out = fence.clamp(state.position)
            if out:
                idx = [c.index for c in out]
                vel = state.velocity.copy()
                vel[idx] = (pos[idx] - prev[idx]) / dt_s
                state = VehicleState(pos, vel)
                fenced = tuple(idx)
        t = float(truth.t)
        yield StepEvent(t * ts, state.position.copy(), state.velocity.copy(), goals.copy(),
                        rates, removed, payload.copy(), truth.values.copy(), sprayed_at, fenced)


def _context(t, dt, pos_model, sensors_model, readings, payload, max_rate, radius_model,
             extras) -> SprayContext:
    d = np.sum((sensors_model[:, None, :] - pos_model[None, :, :]) ** 2, axis=2)
    return SprayContext(
        t=t, dt=dt, positions=pos_model, sensor_positions=sensors_model, readings=readings,
        assignment=np.argmin(d, axis=1), payload_left=payload.copy(), max_rate=max_rate,
        footprint_radius=radius_model, extras=extras,
    )


def _sprays(rates: np.ndarray, pos_model: np.ndarray, radius_model: float) -> list:
    return [
        (Spray(position=(float(pos_model[i, 0]), float(pos_model[i, 1])), rate=float(rates[i]),
               radius=radius_model), i)
        for i in range(len(rates))
        if rates[i] > 0
    ]


def simulate(
    mission: Mission,
    options: SimOptions = SimOptions(),
    progress: Callable[[float], None] | None = None,
) -> SimResult:
    """Drain `evolve` into a SimResult (sample series, goal history, snapshots, gif frames)."""
    t0 = time.perf_counter()
    events = evolve(mission, options)  # validates before anything runs
    t_end = float(mission.run.t_end)  # seconds, like every event time
    snap_times = list(options.snapshot_times if options.snapshot_times is not None
                      else [t_end * f for f in (1 / 6, 2 / 6, 3 / 6, 4 / 6, 5 / 6, 5.5 / 6)])
    frame_times = list(np.linspace(0.0, t_end, max(options.frames, 0) + 1)[1:]) \
        if options.frames else []
    dt = float(mission.model.dt) * float(mission.field.time_scale_s)
    n = int(mission.vehicles.count)
    ts, tot, am = [], [], []
    gt, gpos, ggoal = [], [], []
    snaps, frames = [], []
    sprayed = np.zeros(n)
    killed = np.zeros(n)
    read = np.zeros(n, dtype=int)
    dt_model = float(mission.model.dt)
    clamps = 0
    goals_now = np.asarray(mission.vehicles.initial_m, dtype=float).reshape(-1, 2)
    for ev in events:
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
            sprayed += ev.rates * dt_model
            killed += ev.removed
            goals_now = ev.goals_m
            clamps += len(ev.fenced)
            while snap_times and ev.t >= snap_times[0] - dt / 2:
                snaps.append((ev.t, ev.values, ev.positions_m, goals_now))
                snap_times.pop(0)
            while frame_times and ev.t >= frame_times[0] - dt / 2:
                frames.append((ev.t, ev.values, ev.positions_m, goals_now))
                frame_times.pop(0)
            if progress is not None:
                progress(ev.t)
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
        killed=killed,
        payload=float(mission.vehicles.payload),
        snapshots=snaps,
        frames=frames,
        extent_m=(xmin, xmax, ymin, ymax),
        clamps=clamps,
        sensors_read=read,
        wall_time_s=time.perf_counter() - t0,
        sensor_positions_m=np.asarray(mission.sensors.positions_m, dtype=float).reshape(-1, 2),
    )
