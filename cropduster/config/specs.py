"""The mission's frozen dataclasses, one per TOML table, each validating itself in __post_init__
(so a spec built directly in Python is checked like one read from a file), and Mission, which
checks what spans tables (positions inside the field, times against the model step).

Units. Everything in a mission is SI (metres in the field's local frame, x east / y north; seconds)
EXCEPT the `[model]` table and pest amounts, which are in the paper's model units: one model length
unit is `field.scale_m` metres, one model time unit is `field.time_scale_s` seconds. Model
coordinates: (xy_m - bbox_min) / scale_m, so the field's bounding box becomes [0, W] x [0, H].
"""

from __future__ import annotations

import math
import re
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import shapely
from shapely.geometry import Polygon

from cropduster.config.checks import Written, _points, _polygon, _short
from cropduster.config.frozen import FrozenMapping
from cropduster.config.limits import (
    DEFAULT_MAX_MEMORY_MB,
    DEFAULT_MAX_STEPS,
    check_field_scale,
    check_run_limits,
)
from cropduster.config.rates import _rate_function
from cropduster.config.tomlwrite import dumps_toml
from cropduster.errors import ConfigError
from cropduster.config.expr import ExpressionError
from cropduster.geo import GeoOrigin
from cropduster.validate import boolean, choice, integer, nonneg, positive, real, string

BOUNDARY_PARAMETERS = {"dirichlet": ("value",), "neumann": ("flux",), "robin": ("c1", "c2")}
BOUNDARY_KINDS = tuple(BOUNDARY_PARAMETERS)
LINK_LOSS_ACTIONS = ("land", "brake", "rtl", "off")  # vehicles.link_loss_action
PUMP_METHODS = ("sprayer", "servo")  # vehicles.pump_method
COVERAGE_KINDS = ("centralized", "distributed")
MOTION_KINDS = ("cvt", "path")
RADIUS_RULES = ("exact", "paper")
ESTIMATOR_KINDS = ("model", "readings")
AT_END_KINDS = ("rtl", "land")  # run.at_end: how `cropduster fly` ends each flight
OUTPUT_NAMES = ("summary.json", "total.png", "snapshots.png", "field.gif")
AUTOPILOTS = ("ardupilot", "px4")
SPRAY_COMMANDS = ("servo", "sprayer")
# keys that were renamed to say their unit: old key path -> (new key path, unit)
RENAMED_KEYS = {
    "control.start_t": ("control.start_s", "seconds"),
    "control.goal_period": ("control.goal_period_s", "seconds"),
    "control.initial_radius": ("control.initial_radius_m", "metres"),
    "control.delta_r": ("control.delta_r_m", "metres"),
    "run.t_end": ("run.t_end_s", "seconds"),
}
_LAW_RE = re.compile(r"^[A-Za-z_][A-Za-z0-9_\-]*$")


@dataclass(frozen=True)
class BoundarySpec:
    """Field-model boundary: dirichlet (value), neumann (flux dρ/dn), robin (dρ/dn = c1 + c2·ρ)."""

    kind: str = "neumann"
    value: float = 0.0
    flux: float = 0.0
    c1: float = 0.0
    c2: float = 0.0

    def __post_init__(self) -> None:
        choice("model.boundary.kind", self.kind, BOUNDARY_KINDS)
        for name in ("value", "flux", "c1", "c2"):
            object.__setattr__(self, name, real(f"model.boundary.{name}", getattr(self, name)))

    def parameters(self) -> tuple[str, ...]:
        """The keys that mean something for this kind."""
        return BOUNDARY_PARAMETERS[self.kind]

    def to_field(self) -> Any:
        """The field package's boundary object (Dirichlet, Neumann or Robin)."""
        from cropduster.field import Dirichlet, Neumann, Robin  # heavy: import on use

        kinds = {"dirichlet": Dirichlet, "neumann": Neumann, "robin": Robin}
        return kinds[self.kind](*(getattr(self, p) for p in self.parameters()))


@dataclass(frozen=True)
class ModelSpec:
    """The pest model in model units: Caputo order alpha, Riesz order beta, grid nx x ny, dt."""

    alpha: float = 1.0
    beta: float = 2.0
    diffusivity: float = 0.01
    boundary: BoundarySpec = field(default_factory=BoundarySpec)
    nx: int = 56
    ny: int = 56
    dt: float = 0.002
    history: str = "fast"
    tolerance: float = 1e-9
    initial: float = 0.0

    def __post_init__(self) -> None:
        # the field package owns these rules (and is heavy: import on use, as config.limits)
        from cropduster.field.parameters import check_parameters

        if not isinstance(self.boundary, BoundarySpec):
            raise ConfigError("model.boundary", self.boundary, "must be a table")
        check_parameters(prefix="model.", diffusivity=self.diffusivity, dt=self.dt,
                         alpha=self.alpha, beta=self.beta, boundary=self.boundary.to_field(),
                         history=self.history, tolerance=self.tolerance)
        integer("model.nx", self.nx, 4, 4096)
        integer("model.ny", self.ny, 4, 4096)
        nonneg("model.initial", self.initial)  # a mission starts from a uniform density >= 0


@dataclass(frozen=True, eq=False)
class FieldSpec:
    """Field polygon and no-spray zones in local metres; the metre/second <-> model scales."""

    polygon: Polygon
    no_spray: tuple[Polygon, ...] = ()
    scale_m: float = 1.0
    time_scale_s: float = 1.0
    origin: GeoOrigin | None = None
    # where each no-spray zone was written (field.no_spray_m[j], or a zone of field.geojson)
    no_spray_written: tuple[Written, ...] = field(default=(), repr=False, compare=False)

    def __post_init__(self) -> None:
        _polygon("field.polygon", self.polygon)
        for i, zone in enumerate(self.no_spray):
            _polygon(f"field.no_spray[{i}]", zone)
            if not zone.intersects(self.polygon):
                where = (self.no_spray_written[i] if i < len(self.no_spray_written)
                         else Written(f"field.no_spray[{i}]", _short(zone.wkt)))
                raise where.error("outside the field")
        object.__setattr__(self, "scale_m", positive("field.scale_m", self.scale_m))
        object.__setattr__(self, "time_scale_s", positive("field.time_scale_s", self.time_scale_s))
        if self.origin is not None and not isinstance(self.origin, GeoOrigin):
            raise ConfigError("field.origin", self.origin, "must be a GeoOrigin")
        check_field_scale(self.scale_m, self.width, self.height)

    @property
    def bbox_min_m(self) -> np.ndarray:
        """South-west corner of the bounding box (metres): the model frame's origin."""
        return np.array(self.polygon.bounds[:2], dtype=float)

    @property
    def width(self) -> float:
        """Bounding-box width in model units (the grid's `width`)."""
        minx, _, maxx, _ = self.polygon.bounds
        return (maxx - minx) / self.scale_m

    @property
    def height(self) -> float:
        """Bounding-box height in model units (the grid's `height`)."""
        _, miny, _, maxy = self.polygon.bounds
        return (maxy - miny) / self.scale_m

    def to_model(self, xy_m: Any) -> np.ndarray:
        """Local metres (..., 2) -> model units (..., 2)."""
        return (np.asarray(xy_m, dtype=float) - self.bbox_min_m) / self.scale_m

    def to_metres(self, xy_model: Any) -> np.ndarray:
        """Model units (..., 2) -> local metres (..., 2)."""
        return np.asarray(xy_model, dtype=float) * self.scale_m + self.bbox_min_m

    def t_model(self, t_s: float) -> float:
        """Seconds -> model time."""
        return t_s / self.time_scale_s

    def t_seconds(self, t_model: float) -> float:
        """Model time -> seconds."""
        return t_model * self.time_scale_s

    def _poly_to_model(self, poly: Polygon) -> Polygon:
        m = self.bbox_min_m
        s = self.scale_m
        return shapely.transform(poly, lambda c: (c - m) / s)

    def polygon_model(self) -> Polygon:
        """The field polygon in model units (e.g. the region for coverage)."""
        return self._poly_to_model(self.polygon)

    def no_spray_model(self) -> tuple[Polygon, ...]:
        """No-spray zones in model units."""
        return tuple(self._poly_to_model(z) for z in self.no_spray)

    def contains_m(self, xy_m: Any, tol: float = 1e-9) -> np.ndarray:
        """True for points (k, 2) inside or on the boundary of the field (metres)."""
        pts = np.atleast_2d(np.asarray(xy_m, dtype=float))
        grown = self.polygon.buffer(tol * max(1.0, self.scale_m))
        return shapely.covers(grown, shapely.points(pts))


@dataclass(frozen=True, eq=False)
class SourceSpec:
    """A point source in model units: path rows (t, x, y) interpolated linearly, rate(t) >= 0.

    Before the first path time the source sits at the first point, after the last at the last.
    """

    path_model: np.ndarray
    rate_spec: Any = 0.0
    _rate: Callable[[float], float] = field(init=False, repr=False)
    rate_text: str = field(init=False)
    index: int | None = None  # its place in the mission's [[sources]], for error messages
    written: Written | None = None  # the path or position_m as written in the file (seconds, metres)

    def __post_init__(self) -> None:
        path = _points(f"{self._key}.path", self.path_model, 3, 1)
        if np.any(np.diff(path[:, 0]) <= 0.0):
            where = self.written or Written(f"{self._key}.path", _short(path.tolist()))
            raise where.error("times must increase")
        object.__setattr__(self, "path_model", path)
        spec = self.rate_spec
        if isinstance(spec, int | float) and not isinstance(spec, bool):
            spec = {"form": "constant", "value": spec}
        text, fn = _rate_function(f"{self._key}.rate", spec)
        object.__setattr__(self, "rate_text", text)
        object.__setattr__(self, "_rate", fn)

    @property
    def _key(self) -> str:
        return "sources" if self.index is None else f"sources[{self.index}]"

    def position(self, t_model: float) -> tuple[float, float]:
        """Source position (model units) at model time t."""
        p = self.path_model
        return float(np.interp(t_model, p[:, 0], p[:, 1])), float(np.interp(t_model, p[:, 0], p[:, 2]))

    def rate(self, t_model: float) -> float:
        """Deposit rate (model amount per model time unit) at model time t: finite and >= 0
        wherever it is evaluated (every model step), else ConfigError naming sources[i].rate."""
        key = f"{self._key}.rate"
        try:
            r = float(self._rate(t_model))
        except ExpressionError as exc:
            raise ConfigError(key, self.rate_text, str(exc)) from None
        if not (math.isfinite(r) and r >= 0.0):
            raise ConfigError(key, self.rate_text, f"must be finite and >= 0 (is {r!r} at model "
                              f"t={t_model:g})")
        return r

    @property
    def moving(self) -> bool:
        return len(self.path_model) > 1


@dataclass(frozen=True, eq=False)
class SensorSpec:
    """Ground sensors: positions (metres), noise std (model density units), sample period (s)."""

    positions_m: np.ndarray
    noise_std: float = 0.0
    period_s: float = 0.1
    collocated: bool = False
    mesh: tuple[int, int] | None = None
    csv: str | None = None
    max_age_s: float | None = None  # readings this far behind the newest are stale (default 10 periods)
    clock_tolerance_s: float | None = None  # how far past "now" a reading may be stamped (default 1 period)
    # the largest believable value (model density units): a reading above it is refused as
    # "too-large". None: no bound (the sources are a forecast, not a limit on the real field)
    max_value: float | None = None

    def __post_init__(self) -> None:
        object.__setattr__(self, "positions_m", _points("sensors.positions", self.positions_m))
        nonneg("sensors.noise_std", self.noise_std)
        positive("sensors.period_s", self.period_s)
        for key, periods in (("max_age_s", 10.0), ("clock_tolerance_s", 1.0)):
            v = getattr(self, key)
            v = periods * self.period_s if v is None else positive(f"sensors.{key}", v)
            object.__setattr__(self, key, v)
        boolean("sensors.collocated", self.collocated)
        if self.max_value is not None:
            v = positive("sensors.max_value", self.max_value)
            if v <= 3.0 * self.noise_std:
                raise ConfigError("sensors.max_value", self.max_value, "must be > 3 x "
                                  f"sensors.noise_std = {3.0 * self.noise_std:g} (noise alone "
                                  "would exceed it at zero density)")
            object.__setattr__(self, "max_value", v)

    @property
    def count(self) -> int:
        return len(self.positions_m)


@dataclass(frozen=True, eq=False)
class VehicleSpec:
    """The drone team. kp [1/s^2], kv [1/s] in seconds; spray rate and payload in model amounts."""

    count: int
    initial_m: np.ndarray
    order: int = 2
    kp: float = 6.0
    kv: float = 1.0
    max_speed_m_s: float = 10.0
    max_accel_m_s2: float = 5.0
    spray_max_rate: float = 1.0
    payload: float = 8.0
    footprint_radius_m: float = 1.0
    altitude_m: float = 5.0
    paths_m: tuple[np.ndarray, ...] | None = None
    # safety and refill (cropduster.safety, cropduster.control): setpoints stay fence_margin_m
    # inside the field; 0 = no separation rule; a drone silent for link_timeout_s is treated as
    # lost; refill_s on the ground at home
    fence_margin_m: float = 0.0
    min_separation_m: float = 0.0
    spray_overhang_m: float = 0.0  # how far a footprint may hang past the field's bounding box
    link_timeout_s: float = 1.0
    refill_s: float = 120.0
    pump_servo: int = 9  # the autopilot output (SERVOn) that drives the pump
    # the onboard link-loss measure (ArduPilot, set when a vehicle is prepared): the GCS failsafe
    # (FS_GCS_ENABLE: land 5, brake 7, rtl 1; off leaves it alone) after gcs_failsafe_timeout_s
    # without the planner's heartbeat; pump_method "servo" (DO_SET_SERVO: sprays at any speed,
    # but the output holds its PWM through every failsafe and disarm: a two-way cut sprays on)
    # or "sprayer" (AC_Sprayer: stops by itself below SPRAY_SPEED_MIN, so a copter braking in
    # a failsafe stops spraying; it never sprays in a hover). README "Link loss".
    link_loss_action: str = "land"
    gcs_failsafe_timeout_s: float = 5.0
    pump_method: str = "servo"

    def __post_init__(self) -> None:
        from cropduster.guidance.dynamics import check_gains  # heavy: import on use

        integer("vehicles.count", self.count, 1, 256)
        init = _points("vehicles.initial_m", self.initial_m)
        if len(init) != self.count:
            raise ConfigError(
                "vehicles.initial_m",
                _short(init.tolist()),
                f"needs {self.count} positions (vehicles.count)",
            )
        object.__setattr__(self, "initial_m", init)
        check_gains(self.order, self.kp, self.kv, prefix="vehicles.")  # the dynamics' own rules
        positive("vehicles.max_speed_m_s", self.max_speed_m_s)
        positive("vehicles.max_accel_m_s2", self.max_accel_m_s2)
        nonneg("vehicles.spray_max_rate", self.spray_max_rate)
        nonneg("vehicles.payload", self.payload)
        positive("vehicles.footprint_radius_m", self.footprint_radius_m)
        positive("vehicles.altitude_m", self.altitude_m)
        nonneg("vehicles.fence_margin_m", self.fence_margin_m)
        nonneg("vehicles.min_separation_m", self.min_separation_m)
        nonneg("vehicles.spray_overhang_m", self.spray_overhang_m)
        if not 0.0 < real("vehicles.link_timeout_s", self.link_timeout_s) <= 1.5:
            raise ConfigError("vehicles.link_timeout_s", self.link_timeout_s,
                              "must be in (0, 1.5] (a lost drone leaves the CVT within 2 s)")
        nonneg("vehicles.refill_s", self.refill_s)
        integer("vehicles.pump_servo", self.pump_servo, 1, 16)
        choice("vehicles.link_loss_action", self.link_loss_action, LINK_LOSS_ACTIONS)
        if not 2.0 <= real("vehicles.gcs_failsafe_timeout_s", self.gcs_failsafe_timeout_s) <= 120.0:
            raise ConfigError("vehicles.gcs_failsafe_timeout_s", self.gcs_failsafe_timeout_s,
                              "must be in [2, 120] s (ArduCopter's FS_GCS_TIMEOUT range)")
        choice("vehicles.pump_method", self.pump_method, PUMP_METHODS)
        if self.paths_m is not None:
            object.__setattr__(self, "paths_m", self._paths())

    def _paths(self) -> tuple[np.ndarray, ...]:
        """vehicles.paths_m: one list of [x, y] waypoints (metres) per vehicle, in vehicle order."""
        paths = self.paths_m
        if not isinstance(paths, list | tuple):
            raise ConfigError(
                "vehicles.paths_m", _short(paths), "must be a list of waypoint lists, one per vehicle"
            )
        out = tuple(_points(f"vehicles.paths_m[{i}]", p) for i, p in enumerate(paths))
        if len(out) != self.count:
            raise ConfigError(
                "vehicles.paths_m",
                _short([p.tolist() for p in out]),
                f"needs {self.count} paths (vehicles.count)",
            )
        return out


@dataclass(frozen=True, eq=False)
class ControlSpec:
    """Control law (by name, with parameters), when it starts, goal period, coverage variant.

    motion: "cvt" (fly to the CVT goals) or "path" (fly vehicles.paths_m open loop).
    radius_rule: distributed coverage's stopping rule, "exact" (the default: the drone's local
    continuous cell, goals equal the centralized ones) or "paper" (R_i > 2 x farthest cell sensor).
    """

    law: str = "original"
    params: Mapping[str, Any] = field(default_factory=dict)
    start_s: float = 0.0
    goal_period_s: float = 0.1
    coverage: str = "centralized"
    initial_radius_m: float = 0.05
    delta_r_m: float = 0.02
    swath_m: float = 1.0
    motion: str = "cvt"
    radius_rule: str = "exact"
    # what the CVT weights and spray laws read: "model" (cropduster.estimator.filter) or "readings"
    # (the paper: the latest raw readings); max_dose: the overdose guard (model density units of
    # pesticide applied per node over the run; None = no guard)
    estimator: str = "model"
    max_dose: float | None = None

    def __post_init__(self) -> None:
        law = string("control.law", self.law)
        if not _LAW_RE.match(law):
            raise ConfigError("control.law", self.law, "must be a name like 'original'")
        if not isinstance(self.params, Mapping):
            raise ConfigError("control.params", self.params, "must be a table")
        for k, v in self.params.items():
            if isinstance(v, float) and not math.isfinite(v):
                raise ConfigError(f"control.params.{k}", v, "must be finite")
            if not isinstance(v, bool | int | float | str):
                raise ConfigError(f"control.params.{k}", v, "must be a number, string or bool")
        object.__setattr__(self, "params", FrozenMapping(self.params))
        nonneg("control.start_s", self.start_s)
        positive("control.goal_period_s", self.goal_period_s)
        choice("control.coverage", self.coverage, COVERAGE_KINDS)
        positive("control.initial_radius_m", self.initial_radius_m)
        positive("control.delta_r_m", self.delta_r_m)
        positive("control.swath_m", self.swath_m)
        choice("control.motion", self.motion, MOTION_KINDS)
        choice("control.radius_rule", self.radius_rule, RADIUS_RULES)
        choice("control.estimator", self.estimator, ESTIMATOR_KINDS)
        if self.max_dose is not None:
            positive("control.max_dose", self.max_dose)


@dataclass(frozen=True)
class RunSpec:
    """How long to run (seconds), which outputs to write, the random seed for sensor noise, and
    how a flight ends (`cropduster fly`: every pump off, then "rtl" or "land")."""

    t_end_s: float = 1.0
    outputs: tuple[str, ...] = OUTPUT_NAMES
    seed: int = 0
    max_steps: int = DEFAULT_MAX_STEPS  # limits a user can raise (see config/limits.py)
    max_memory_mb: float = DEFAULT_MAX_MEMORY_MB
    at_end: str = "rtl"

    def __post_init__(self) -> None:
        positive("run.t_end_s", self.t_end_s)
        integer("run.max_steps", self.max_steps, 1, 2**63 - 1)
        positive("run.max_memory_mb", self.max_memory_mb)
        if not isinstance(self.outputs, tuple):
            raise ConfigError("run.outputs", self.outputs, "must be a list of names")
        for i, name in enumerate(self.outputs):
            choice(f"run.outputs[{i}]", name, OUTPUT_NAMES)
        integer("run.seed", self.seed, 0, 2**63 - 1)
        choice("run.at_end", self.at_end, AT_END_KINDS)


@dataclass(frozen=True)
class PlanSpec:
    """How `cropduster plan` writes missions (table [plan], all optional).

    autopilot: firmware the files are for ("ardupilot": row 0 home, DO_SET_SERVO; "px4").
    spray: "servo" (DO_SET_SERVO on output vehicles.pump_servo, PWM from `pwm_off` to `pwm_full`
    (that output's SERVOn_MIN/MAX: 1000, 2000 on the missions' spray drone, sim/params/
    spray-drone.parm; bare ArduCopter has 1100, 1900; upload checks them) linear in
    rate / vehicles.spray_max_rate, in steps of `pwm_step` us) or "sprayer" (DO_SPRAYER on/off;
    the rate is then the autopilot's SPRAY_PUMP_RATE). tolerance_m: waypoint simplification
    tolerance (metres, synchronous: at every time of the simulated flight). tank: pesticide one
    sortie carries (model amount; None = vehicles.payload). fence_margin_m: how far outside the
    field the inclusion fence lies and how far waypoints keep from exclusion zones.
    takeoff_s: seconds from MISSION_START to the takeoff altitude, where the schedule starts
    (about 7 s to 4 m on the emulator, spool-up included; 6.3 s to 3.2 m on ArduCopter SITL)."""

    autopilot: str = "ardupilot"
    spray: str = "servo"
    pwm_off: int = 1000
    pwm_full: int = 2000
    pwm_step: int = 50
    tolerance_m: float = 0.5
    tank: float | None = None
    fence_margin_m: float = 3.0
    takeoff_s: float = 8.0

    def __post_init__(self) -> None:
        choice("plan.autopilot", self.autopilot, AUTOPILOTS)
        choice("plan.spray", self.spray, SPRAY_COMMANDS)
        integer("plan.pwm_off", self.pwm_off, 500, 2500)
        integer("plan.pwm_full", self.pwm_full, 500, 2500)
        if self.pwm_full <= self.pwm_off:
            raise ConfigError("plan.pwm_full", self.pwm_full, f"must be > plan.pwm_off = {self.pwm_off}")
        integer("plan.pwm_step", self.pwm_step, 1, self.pwm_full - self.pwm_off)
        positive("plan.tolerance_m", self.tolerance_m)
        if self.tank is not None:
            positive("plan.tank", self.tank)
        nonneg("plan.fence_margin_m", self.fence_margin_m)
        nonneg("plan.takeoff_s", self.takeoff_s)


@dataclass(frozen=True, eq=False)
class Mission:
    """A whole mission; `raw` is the (override-applied) TOML tree it was built from."""

    name: str
    field: FieldSpec
    model: ModelSpec
    sources: tuple[SourceSpec, ...]
    sensors: SensorSpec
    vehicles: VehicleSpec
    control: ControlSpec
    run: RunSpec
    description: str = ""
    path: Path | None = None
    raw: Mapping[str, Any] = field(default_factory=dict, repr=False)
    plan: PlanSpec = field(default_factory=PlanSpec)

    def __post_init__(self) -> None:
        f = self.field
        for i, s in enumerate(self.sources):
            p = s.path_model[:, 1:]
            tol = 1e-9
            if np.any(p < -tol) or np.any(p[:, 0] > f.width + tol) or np.any(p[:, 1] > f.height + tol):
                # the model domain is the bounding box: a source there is on the grid
                where = s.written or Written(f"sources[{i}].path", _short(f.to_metres(p).tolist()))
                raise where.error("outside the field")
        self._require_inside("sensors.positions", self.sensors.positions_m)
        self._require_inside("vehicles.initial_m", self.vehicles.initial_m)
        if self.vehicles.paths_m is None and self.control.motion == "path":
            raise ConfigError("vehicles.paths_m", None, "is required when control.motion = 'path'")
        for i, path in enumerate(self.vehicles.paths_m or ()):
            self._require_inside(f"vehicles.paths_m[{i}]", path)
        dt_s = self.model.dt * f.time_scale_s
        if self.run.t_end_s < dt_s:
            raise ConfigError("run.t_end_s", self.run.t_end_s, f"shorter than one model step ({dt_s} s)")
        check_run_limits(self.model, self.run.t_end_s, f.time_scale_s, self.run.max_steps,
                         self.run.max_memory_mb)
        if self.control.goal_period_s < dt_s * (1 - 1e-9):
            raise ConfigError(
                "control.goal_period_s",
                self.control.goal_period_s,
                f"shorter than one model step ({dt_s} s)",
            )
        if self.control.start_s > self.run.t_end_s:
            raise ConfigError("control.start_s", self.control.start_s, "after run.t_end_s")
        t_end = f.t_model(self.run.t_end_s)
        for i, s in enumerate(self.sources):
            for t in np.linspace(0.0, t_end, 65):  # a first look; the run checks every step
                try:
                    s.rate(float(t))
                except ConfigError as exc:
                    raise ConfigError(f"sources[{i}].rate", s.rate_text, exc.reason) from None

    def _require_inside(self, key: str, points_m: np.ndarray) -> None:
        """ConfigError naming key[i] (or the CSV row the sensors came from) for the first of the
        points (metres) outside the field."""
        inside = self.field.contains_m(points_m)
        if not inside.all():
            i = int(np.argmin(inside))
            where = Written(f"{key}[{i}]", points_m[i].tolist())
            if key == "sensors.positions" and self.sensors.csv is not None:
                where = Written("sensors.csv", self.sensors.csv, f"row {i + 1}: {points_m[i].tolist()} is ")
            raise where.error("outside the field polygon")

    @property
    def t_end_model(self) -> float:
        """run.t_end_s in model time units."""
        return self.field.t_model(self.run.t_end_s)

    def to_toml(self) -> str:
        """The mission as TOML text (from `raw`, file paths made absolute); loads back equal."""
        return dumps_toml(self.raw)
