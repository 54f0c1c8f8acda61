"""The mission's frozen dataclasses, one per TOML table, each validating itself in __post_init__
(so a spec built directly in Python is checked like one read from a file), and Mission, which
checks what spans tables (positions inside the field, times against the model step).

Units. Everything in a mission is SI (metres in the field's local frame, x east / y north; seconds)
EXCEPT the `[model]` table and pest amounts, which are in the paper's model units: one model length
unit is `field.scale_m` metres, one model time unit is `field.time_scale_s` seconds. Model
coordinates: (xy_m - bbox_min) / scale_m, so the field's bounding box becomes [0, W] x [0, H].
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import shapely
from shapely.geometry import Polygon

from cropduster.choices import AtEnd, Autopilot, DoseBasis, PumpMethod, values
from cropduster.config.checks import Written, check_points, check_polygon, shorten
from cropduster.config.expr import ExpressionError
from cropduster.config.limits import (
    DEFAULT_MAX_MEMORY_MB,
    DEFAULT_MAX_STEPS,
    check_field_scale,
    check_run_limits,
)
from cropduster.config.product import OperatorSpec, ProductSpec, SprayerSpec
from cropduster.config.rates import rate_function
from cropduster.config.refill import RefillSpec, check_station
from cropduster.config.team import ControlSpec, VehicleSpec
from cropduster.config.tomlwrite import dumps_toml
from cropduster.errors import ConfigError
from cropduster.geo import GeoOrigin
from cropduster.validate import boolean, choice, integer, nonneg, positive, real
from cropduster.weather.spec import WeatherSpec

BOUNDARY_PARAMETERS = {"dirichlet": ("value",), "neumann": ("flux",), "robin": ("c1", "c2")}
BOUNDARY_KINDS = tuple(BOUNDARY_PARAMETERS)
AT_END_KINDS = values(AtEnd)  # run.at_end: how `cropduster fly` ends each flight
OUTPUT_NAMES = ("summary.json", "total.png", "snapshots.png", "field.gif")
AUTOPILOTS = values(Autopilot, exclude=(Autopilot.AUTO,))  # plan.autopilot: files are for one
SPRAY_COMMANDS = values(PumpMethod)  # plan.spray
DOSE_BASES = values(DoseBasis)  # plan.dose
# superseded key paths, refused with their replacement: old key path -> (new key path, unit)
RENAMED_KEYS = {
    "control.start_t": ("control.start_s", "seconds"),
    "control.goal_period": ("control.goal_period_s", "seconds"),
    "control.initial_radius": ("control.initial_radius_m", "metres"),
    "control.delta_r": ("control.delta_r_m", "metres"),
    "run.t_end": ("run.t_end_s", "seconds"),
}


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
        check_parameters(
            prefix="model.",
            diffusivity=self.diffusivity,
            dt=self.dt,
            alpha=self.alpha,
            beta=self.beta,
            boundary=self.boundary.to_field(),
            history=self.history,
            tolerance=self.tolerance,
        )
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
    name: str | None = None  # the field's name in its GIS file (field.file, field.name)
    _bounds: tuple[float, float, float, float] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        check_polygon("field.polygon", self.polygon)
        # its bounds (minx, miny, maxx, maxy) read once: every frame conversion uses them
        object.__setattr__(self, "_bounds", tuple(float(b) for b in self.polygon.bounds))
        for i, zone in enumerate(self.no_spray):
            check_polygon(f"field.no_spray[{i}]", zone)
            if not zone.intersects(self.polygon):
                written = self.no_spray_written
                at = written[i] if i < len(written) else Written(f"field.no_spray[{i}]", shorten(zone.wkt))
                raise at.error("outside the field")
        if self.no_spray:  # a team with nowhere to spray would fly the run for nothing
            import shapely

            left = self.polygon.difference(shapely.union_all(list(self.no_spray)))
            if left.area <= 1e-6 * self.polygon.area:
                reason = "the no-spray zones cover the whole field: nowhere is left to spray"
                if not self.no_spray_written:
                    raise ConfigError("field.no_spray", shorten(self.no_spray[0].wkt), reason)
                raise self.no_spray_written[0].error(reason)
        object.__setattr__(self, "scale_m", positive("field.scale_m", self.scale_m))
        object.__setattr__(self, "time_scale_s", positive("field.time_scale_s", self.time_scale_s))
        if self.origin is not None and not isinstance(self.origin, GeoOrigin):
            raise ConfigError("field.origin", self.origin, "must be a GeoOrigin")
        check_field_scale(self.scale_m, self.width, self.height)

    @property
    def bbox_min_m(self) -> np.ndarray:
        """South-west corner of the bounding box (metres): the model frame's origin."""
        return np.array(self._bounds[:2], dtype=float)

    @property
    def width(self) -> float:
        """Bounding-box width in model units (the grid's `width`)."""
        minx, _, maxx, _ = self._bounds
        return (maxx - minx) / self.scale_m

    @property
    def height(self) -> float:
        """Bounding-box height in model units (the grid's `height`)."""
        _, miny, _, maxy = self._bounds
        return (maxy - miny) / self.scale_m

    def to_model(self, xy_m: Any) -> np.ndarray:
        """Local metres (..., 2) -> model units (..., 2)."""
        model: np.ndarray = (np.asarray(xy_m, dtype=float) - self.bbox_min_m) / self.scale_m
        return model

    def to_metres(self, xy_model: Any) -> np.ndarray:
        """Model units (..., 2) -> local metres (..., 2)."""
        metres: np.ndarray = np.asarray(xy_model, dtype=float) * self.scale_m + self.bbox_min_m
        return metres

    def t_model(self, t_s: float) -> float:
        """Seconds -> model time."""
        return t_s / self.time_scale_s

    def t_seconds(self, t_model: float) -> float:
        """Model time -> seconds."""
        return t_model * self.time_scale_s

    def _poly_to_model(self, poly: Polygon) -> Polygon:
        """A polygon in local metres -> model units (the same affine map as to_model)."""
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
        return np.asarray(shapely.covers(grown, shapely.points(pts)), dtype=bool)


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
        path = check_points(f"{self._key}.path", self.path_model, 3, 1)
        if np.any(np.diff(path[:, 0]) <= 0.0):
            where = self.written or Written(f"{self._key}.path", shorten(path.tolist()))
            raise where.error("times must increase")
        object.__setattr__(self, "path_model", path)
        spec = self.rate_spec
        if isinstance(spec, int | float) and not isinstance(spec, bool):
            spec = {"form": "constant", "value": spec}
        text, fn = rate_function(f"{self._key}.rate", spec)
        object.__setattr__(self, "rate_text", text)
        object.__setattr__(self, "_rate", fn)

    @property
    def _key(self) -> str:
        """This source's key path in error messages: sources, or sources[i]."""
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
            raise ConfigError(
                key, self.rate_text, f"must be finite and >= 0 (is {r!r} at model t={t_model:g})"
            )
        return r

    @property
    def moving(self) -> bool:
        """Whether the source follows a path (more than one row)."""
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
    # the sensor registry (docs/sensors.md): a CSV of id,x_m,y_m[,key] naming the only ids
    # accepted, or None (the mesh's or the CSV's positions are ids 0..N-1)
    registry: str | None = None
    keys: str | None = None  # a keys file (ID,KEY_HEX lines): every datagram must then be signed
    position_tolerance_m: float = 5.0  # how far a reading may be from its registered position
    max_clock_step_s: float | None = None  # the clock offset's largest move per minute (default: tolerance)
    ids: tuple[int | str, ...] | None = None  # the registry's ids, in positions_m order

    def __post_init__(self) -> None:
        object.__setattr__(self, "positions_m", check_points("sensors.positions", self.positions_m))
        for key in ("registry", "keys"):
            v = getattr(self, key)
            if v is not None and not isinstance(v, str | Path):
                raise ConfigError(f"sensors.{key}", v, "must be a file name")
        positive("sensors.position_tolerance_m", self.position_tolerance_m)
        if self.ids is not None and len(self.ids) != len(self.positions_m):
            raise ConfigError("sensors.registry", len(self.ids), f"needs {len(self.positions_m)} ids")
        nonneg("sensors.noise_std", self.noise_std)
        positive("sensors.period_s", self.period_s)
        for key, periods in (("max_age_s", 10.0), ("clock_tolerance_s", 1.0)):
            v = getattr(self, key)
            v = periods * self.period_s if v is None else positive(f"sensors.{key}", v)
            object.__setattr__(self, key, v)
        tolerance_s = self.clock_tolerance_s
        if tolerance_s is None:  # set by the loop just above
            raise AssertionError("sensors.clock_tolerance_s was not set")
        step = self.max_clock_step_s
        step = tolerance_s if step is None else positive("sensors.max_clock_step_s", step)
        object.__setattr__(self, "max_clock_step_s", float(step))
        boolean("sensors.collocated", self.collocated)
        if self.max_value is not None:
            v = positive("sensors.max_value", self.max_value)
            if v <= 3.0 * self.noise_std:
                raise ConfigError(
                    "sensors.max_value",
                    self.max_value,
                    "must be > 3 x "
                    f"sensors.noise_std = {3.0 * self.noise_std:g} (noise alone "
                    "would exceed it at zero density)",
                )
            object.__setattr__(self, "max_value", v)

    @property
    def count(self) -> int:
        """How many ground sensors."""
        return len(self.positions_m)

    @property
    def sensor_ids(self) -> tuple[int | str, ...]:
        """The ground sensors' ids in positions_m order: the registry's, else 0..N-1."""
        return self.ids if self.ids is not None else tuple(range(len(self.positions_m)))


@dataclass(frozen=True)
class RunSpec:
    """How long to run (seconds), which outputs to write, the random seed for sensor noise, and
    how a flight ends (`cropduster fly`: every pump off, then "rtl" or "land")."""

    t_end_s: float = 1.0
    outputs: tuple[str, ...] = OUTPUT_NAMES
    seed: int = 0
    max_steps: int = DEFAULT_MAX_STEPS  # limits a user can raise (see config/limits.py)
    max_memory_mb: float = DEFAULT_MAX_MEMORY_MB
    at_end: AtEnd = AtEnd.RTL

    def __post_init__(self) -> None:
        positive("run.t_end_s", self.t_end_s)
        integer("run.max_steps", self.max_steps, 1, 2**63 - 1)
        positive("run.max_memory_mb", self.max_memory_mb)
        if not isinstance(self.outputs, tuple):
            raise ConfigError("run.outputs", self.outputs, "must be a list of names")
        for i, name in enumerate(self.outputs):
            choice(f"run.outputs[{i}]", name, OUTPUT_NAMES)
        integer("run.seed", self.seed, 0, 2**63 - 1)
        object.__setattr__(self, "at_end", AtEnd(choice("run.at_end", self.at_end, AT_END_KINDS)))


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
    (about 7 s to 4 m on the emulator, spool-up included; 6.3 s to 3.2 m on ArduCopter SITL).
    dose: "time" (each spray leg's PWM releases the closed loop's amount over the leg's modelled
    time) or "metre" (the PWM is the leg's rate per metre at the sortie's reference speed, which
    the pump guard scales by ground speed in AUTO: CDG_DOSE_SPD, set by `upload`; "servo" only)."""

    autopilot: Autopilot = Autopilot.ARDUPILOT
    spray: PumpMethod = PumpMethod.SERVO
    pwm_off: int = 1000
    pwm_full: int = 2000
    pwm_step: int = 50
    tolerance_m: float = 0.5
    tank: float | None = None
    fence_margin_m: float = 3.0
    takeoff_s: float = 8.0
    dose: DoseBasis = DoseBasis.TIME

    def __post_init__(self) -> None:
        object.__setattr__(self, "autopilot", Autopilot(choice("plan.autopilot", self.autopilot, AUTOPILOTS)))
        object.__setattr__(self, "spray", PumpMethod(choice("plan.spray", self.spray, SPRAY_COMMANDS)))
        object.__setattr__(self, "dose", DoseBasis(choice("plan.dose", self.dose, DOSE_BASES)))
        if self.dose == DoseBasis.METRE and (
            self.spray != PumpMethod.SERVO or self.autopilot != Autopilot.ARDUPILOT
        ):
            raise ConfigError(
                "plan.dose", str(self.dose), 'needs plan.spray "servo" on ArduPilot (the pump guard)'
            )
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
    # dataclasses.field by its full name: the `field` attribute above shadows it for a reader
    raw: Mapping[str, Any] = dataclasses.field(default_factory=dict, repr=False)
    plan: PlanSpec = dataclasses.field(default_factory=PlanSpec)
    # the job's physical tables (cropduster/config/product.py); None/empty: model units only
    product: ProductSpec | None = None
    operator: OperatorSpec | None = None
    sprayer: SprayerSpec = dataclasses.field(default_factory=SprayerSpec)
    refill: RefillSpec | None = None  # the [refill] table (cropduster/config/refill.py); None: none
    weather: WeatherSpec = dataclasses.field(default_factory=WeatherSpec)  # [weather]: calm if absent

    def __post_init__(self) -> None:
        f = self.field
        if self.refill is not None:
            check_station(self.refill, f.polygon, f.no_spray, float(self.vehicles.fence_margin_m))
        for i, s in enumerate(self.sources):
            p = s.path_model[:, 1:]
            tol = 1e-9
            if np.any(p < -tol) or np.any(p[:, 0] > f.width + tol) or np.any(p[:, 1] > f.height + tol):
                # the model domain is the bounding box: a source there is on the grid
                where = s.written or Written(f"sources[{i}].path", shorten(f.to_metres(p).tolist()))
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
        check_run_limits(
            self.model, self.run.t_end_s, f.time_scale_s, self.run.max_steps, self.run.max_memory_mb
        )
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
