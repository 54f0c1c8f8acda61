"""`cropduster simulate`: clock + truth world + in-process vehicles + the Controller.

`evolve()` validates the mission's control set-up (spray law, dynamics, lawnmower or prescribed
paths) at once and returns a generator of step events (pycaputo style); `simulate()` drains it
into a `SimResult`. The truth (`cropduster.simulation.world.TruthWorld`: the field with its sources, the
sensors, the spray sinks) is what the emulator's world steps too; the method is
`cropduster.control.Controller`, the one the planner service flies; the vehicles are
`cropduster.simulation.vehicles.InProcessTeam`. The controller sees only sensor readings.

Per model step: the sensors are sampled when due (every `sensors.period_s`), the team reports
(positions, tanks, link), the controller decides (goals on the goal period, spray rates at the
drones' positions, setpoints one step ahead, events), the truth takes the sprays as sinks for one
step, then the team releases what it sprayed from its tanks and moves to its setpoints.

Units: vehicles move in local metres and seconds (SI, like the planner and the mission's
`run.t_end_s`, `control.start_s`, `control.goal_period_s`, `sensors.period_s`); the field lives in
model units (`model.dt` is model time). Times in events and results are SECONDS. Spray rates
are model amount per model time unit and payloads model amount of pesticide. A vehicle's tank
is charged what it releases (rate x dt: `sprayed`), so it never releases more than its payload
per fill; `killed` is what the field model reports as actually removed (<= sprayed: pesticide
that fell where no pest was left kills nothing).

Motion: `control.motion = "cvt"` flies to the CVT goals; `"path"` flies `vehicles.paths_m` open
loop; the lawnmower law flies its own boustrophedon (cropduster.guidance.lawnmower). Prescribed routes are
a reference point moving along legs kept inside the field, which the vehicle follows through
`Dynamics` (speed and acceleration limits hold), the reference led by the tracking lag (kv/kp)
so the vehicle is on the route on time; every setpoint is clamped into the geofence by the
safety layer. A clamp acts as a wall: the clamped step's velocity is its displacement over dt
(that one step may exceed the acceleration limit) and the step is reported in
`StepEvent.fenced`.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from cropduster.config import Mission
from cropduster.control import Controller, Plan, law_name, make_plan
from cropduster.controller_io import Clamp, Intervention
from cropduster.controller_io import Event as Action
from cropduster.guidance.laws import SprayLaw
from cropduster.sensors import ReadingBatch
from cropduster.simulation.vehicles import InProcessTeam
from cropduster.simulation.world import TruthWorld
from cropduster.weather.truth import drift_report

__all__ = [
    "SimOptions",
    "SampleEvent",
    "GoalEvent",
    "StepEvent",
    "EstimateEvent",
    "SimResult",
    "validate",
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
    link_cuts: Sequence[tuple[int, float, float]] = ()  # (vehicle, from_s, to_s): telemetry lost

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
    tank after it and the truth field (every array is this event's own copy); the controller's
    events (pump off, RTL, takeoff, leaving/rejoining the coverage) and the safety layer's
    interventions of this step, and which drones the coverage used."""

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
    actions: tuple[Action, ...] = ()
    interventions: tuple[Intervention, ...] = ()
    in_coverage: np.ndarray | None = None
    refills: np.ndarray | None = None  # refills completed per drone so far
    refill_queue_s: np.ndarray | None = None  # seconds each drone has waited for the station
    deposit: dict[str, float] | None = None  # the truth's drift ledger so far (weather.truth)


@dataclass(frozen=True)
class EstimateEvent:
    """The planner's estimate right after it took a sample (control.estimator = "model"): its
    amount and its mean and std on the model grid (model units; this event's own copies)."""

    t: float
    amount: float
    mean: np.ndarray
    std: np.ndarray


Event = SampleEvent | GoalEvent | EstimateEvent | StepEvent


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
    estimator: str = "readings"
    amount_estimate: np.ndarray = field(default_factory=lambda: np.empty(0))  # at `t`
    estimates: list[tuple[float, np.ndarray]] = field(default_factory=list)  # at snapshots
    actions: list[tuple[float, int, str, str]] = field(default_factory=list)
    interventions: dict[str, int] = field(default_factory=dict)
    refills: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=int))  # per drone
    refill_queue_s: np.ndarray = field(default_factory=lambda: np.zeros(0))  # per drone
    drift: dict[str, Any] = field(default_factory=dict)  # drift loss (weather.truth.drift_report)

    @property
    def peak(self) -> float:
        """Largest total amount over the run."""
        return float(np.max(self.total))

    @property
    def peak_t(self) -> float:
        """Time of the largest total amount."""
        return float(self.t[int(np.argmax(self.total))])

    @property
    def final(self) -> float:
        """Total amount at the end."""
        return float(self.total[-1])

    def summary(self) -> dict[str, Any]:
        """The run's figures and series as a JSON-ready dict (summary.json)."""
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
            "estimator": self.estimator,
            **({"amount_estimate": self.amount_estimate.tolist()} if len(self.amount_estimate) else {}),
            "events": [{"t": t, "vehicle": i, "kind": k, "reason": why} for t, i, k, why in self.actions],
            "interventions": dict(sorted(self.interventions.items())),
            "refills": [int(k) for k in self.refills],
            "refill_queue_s": [float(q) for q in self.refill_queue_s],
            "drift": self.drift,
        }


# --------------------------------------------------------------------------------------------


def _plan(mission: Mission, options: SimOptions) -> Plan:
    """The run's plan from the mission and the options' law override."""
    return make_plan(mission, options.law, options.law_params)


def validate(mission: Mission, options: SimOptions = SimOptions()) -> None:
    """Check that `mission` can run under `options` (ConfigError naming the key otherwise)."""
    _plan(mission, options)
    if options.control:
        Controller(mission, plan=_plan(mission, options))


def evolve(mission: Mission, options: SimOptions = SimOptions()) -> Iterator[Event]:
    """Validate, then return the closed loop as a generator: a SampleEvent at every sensor
    sample, a GoalEvent at every goal update and a StepEvent after every field step, until
    mission.run.t_end_s. Bad control parameters raise here, before the first step."""
    plan = _plan(mission, options)
    ctrl = None
    if options.control:
        ctrl = Controller(
            mission,
            plan=plan,
            goal=options.goal,
            lloyd_max_iter=options.lloyd_max_iter,
            lloyd_tol=options.lloyd_tol,
        )
    return _loop(mission, options, ctrl)


def _loop(mission: Mission, options: SimOptions, ctrl: Controller | None) -> Iterator[Event]:
    """The closed loop (truth, sensors, the controller, the in-process team) as a stream of events."""
    ts = float(mission.field.time_scale_s)
    dt = float(mission.model.dt)
    dt_s = dt * ts
    t_end = float(mission.run.t_end_s) / ts  # model time from here on
    world = TruthWorld(mission, seed=options.seed)
    team = InProcessTeam(mission, options.link_cuts)
    n_ground = len(world.sensor_ids)
    period = max(float(mission.sensors.period_s) / ts, dt)
    eps = dt * 1e-6
    t = float(world.model.t)
    next_sample = t
    n = team.n
    while True:
        batch: ReadingBatch | tuple[()] = ()
        if t >= next_sample - eps:
            sample = world.sample(team.positions_m)
            batch = sample
            next_sample += period
            ground = np.array(sample.values[:n_ground])
            yield SampleEvent(t * ts, ground, float(np.sum(ground)), world.amount())
        if t >= t_end - dt / 2:
            if ctrl is not None and len(batch):  # the last sample reaches the estimate too
                ctrl.ingest(t * ts, batch)
                yield from _estimate(ctrl, t * ts)
            return
        sprayed_at = team.positions_m.copy()
        if ctrl is None:
            removed = world.step(sprayed_at, np.zeros(n))
            t = float(world.model.t)
            yield StepEvent(
                t * ts,
                team.positions_m.copy(),
                team.velocities_m_s.copy(),
                team.positions_m.copy(),
                np.zeros(n),
                removed,
                team.payload.copy(),
                world.model.values.copy(),
                sprayed_at,
                deposit=dict(world.drift.deposit),
            )
            continue
        cmd = ctrl.step(t * ts, team.observe(t * ts, batch))
        if cmd.goal_update is not None:
            u = cmd.goal_update
            yield GoalEvent(t * ts, sprayed_at, u.goals_m.copy(), u.clamps, u.sensors_read)
        if len(batch):
            yield from _estimate(ctrl, t * ts)
        removed = world.step(sprayed_at, cmd.rates)
        team.apply(t * ts, cmd, dt_s, dt)
        t = float(world.model.t)
        fenced = tuple(
            sorted({iv.vehicle for iv in cmd.interventions if iv.rule in ("geofence", "separation")})
        )
        yield StepEvent(
            t * ts,
            team.positions_m.copy(),
            team.velocities_m_s.copy(),
            cmd.goals_m.copy(),
            cmd.rates.copy(),
            removed,
            team.payload.copy(),
            world.model.values.copy(),
            sprayed_at,
            fenced,
            cmd.events,
            cmd.interventions,
            cmd.in_coverage.copy(),
            ctrl.crew.refills.copy(),
            ctrl.crew.queue_s.copy(),
            dict(world.drift.deposit),
        )


def _estimate(ctrl: Controller, t_s: float) -> Iterator[EstimateEvent]:
    """The controller's estimate now, when its density source is the model estimator."""
    est = getattr(ctrl.density, "estimator", None)
    if est is not None:
        yield EstimateEvent(t_s, float(est.amount()), np.array(est.mean), np.array(est.std))


def simulate(
    mission: Mission,
    options: SimOptions = SimOptions(),
    progress: Callable[[float], None] | None = None,
) -> SimResult:
    """Drain `evolve` into a SimResult (sample series, goal history, snapshots, gif frames)."""
    t0 = time.perf_counter()
    events = evolve(mission, options)  # validates before anything runs
    t_end = float(mission.run.t_end_s)  # seconds, like every event time
    snap_times = list(
        options.snapshot_times
        if options.snapshot_times is not None
        else [t_end * f for f in (1 / 6, 2 / 6, 3 / 6, 4 / 6, 5 / 6, 5.5 / 6)]
    )
    frame_times = list(np.linspace(0.0, t_end, max(options.frames, 0) + 1)[1:]) if options.frames else []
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
    est_am, estimates, est_now = [], [], None
    actions: list[tuple[float, int, str, str]] = []
    notes: dict[str, int] = {}
    refills, queue_s = np.zeros(n, dtype=int), np.zeros(n)
    est_snap = list(snap_times)
    deposit: dict[str, float] = {}
    for ev in events:
        if isinstance(ev, EstimateEvent):
            est_am.append(ev.amount)
            est_now = ev.mean
        elif isinstance(ev, SampleEvent):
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
            actions += [(ev.t - dt, a.vehicle, a.kind.value, a.reason) for a in ev.actions]
            for iv in ev.interventions:
                notes[iv.rule] = notes.get(iv.rule, 0) + 1
            if ev.refills is not None and ev.refill_queue_s is not None:
                refills, queue_s = ev.refills, ev.refill_queue_s
            deposit = ev.deposit if ev.deposit is not None else deposit
            while est_snap and est_now is not None and ev.t >= est_snap[0] - dt / 2:
                estimates.append((ev.t, est_now))
                est_snap.pop(0)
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
        law=law_name(law),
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
        estimator=str(mission.control.estimator),
        amount_estimate=np.array(est_am),
        estimates=estimates,
        actions=actions,
        interventions=notes,
        refills=refills,
        refill_queue_s=queue_s,
        drift=drift_report(deposit, None if mission.product is None else mission.product.kill_per_l),
    )
