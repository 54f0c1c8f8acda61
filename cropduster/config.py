"""Mission files (TOML) -> frozen, validated dataclasses.

Units. Everything in a mission is SI (metres in the field's local frame, x east / y north; seconds)
EXCEPT the `[model]` table and pest amounts, which are in the paper's model units: one model length
unit is `field.scale_m` metres, one model time unit is `field.time_scale_s` seconds. So `model.dt`,
`model.diffusivity`, a source's `rate` (amount per model time unit, with `t` = model time) and
`vehicles.spray_max_rate` / `vehicles.payload` (pest amount = density x model area) keep the
paper's numbers whatever the field size. Model coordinates: (xy_m - bbox_min) / scale_m, so the
field's bounding box becomes [0, W] x [0, H] with the grid's origin at its south-west corner.

Errors. Anything wrong raises ConfigError(key_path, value, reason), e.g.
"model.alpha = 1.5: must be in (0, 1]"; unknown keys are rejected by name.
"""

from __future__ import annotations

import csv
import json
import math
import re
import tomllib
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import shapely
from shapely.geometry import Polygon
from shapely.validation import explain_validity

from cropduster.errors import ConfigError
from cropduster.expr import Expression, ExpressionError
from cropduster.geo import GeoOrigin

BOUNDARY_KINDS = ("dirichlet", "neumann", "robin")
HISTORY_KINDS = ("fast", "exact")
COVERAGE_KINDS = ("centralized", "distributed")
MOTION_KINDS = ("cvt", "path")
RADIUS_RULES = ("exact", "paper")
OUTPUT_NAMES = ("summary.json", "total.png", "snapshots.png", "field.gif")
RATE_FORMS = ("constant", "exp_decay", "pulse")
_LAW_RE = re.compile(r"^[A-Za-z_][A-Za-z0-9_\-]*$")


# ----------------------------------------------------------------------------- value checks
def _real(key: str, value: Any) -> float:
    """A finite real number (ints accepted, bools and NaN/inf rejected)."""
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise ConfigError(key, value, "must be a number")
    v = float(value)
    if not math.isfinite(v):
        raise ConfigError(key, value, "must be finite")
    return v


def _positive(key: str, value: Any) -> float:
    v = _real(key, value)
    if v <= 0.0:
        raise ConfigError(key, value, "must be > 0")
    return v


def _nonneg(key: str, value: Any) -> float:
    v = _real(key, value)
    if v < 0.0:
        raise ConfigError(key, value, "must be >= 0")
    return v


def _integer(key: str, value: Any, lo: int, hi: int) -> int:
    if isinstance(value, bool) or not isinstance(value, int):
        raise ConfigError(key, value, "must be an integer")
    if not lo <= value <= hi:
        raise ConfigError(key, value, f"must be in [{lo}, {hi}]")
    return int(value)


def _string(key: str, value: Any) -> str:
    if not isinstance(value, str):
        raise ConfigError(key, value, "must be a string")
    return value


def _choice(key: str, value: Any, options: Sequence[str]) -> str:
    s = _string(key, value)
    if s not in options:
        raise ConfigError(key, value, f"must be one of {', '.join(options)}")
    return s


def _boolean(key: str, value: Any) -> bool:
    if not isinstance(value, bool):
        raise ConfigError(key, value, "must be true or false")
    return value


def _points(key: str, value: Any, width: int = 2, min_count: int = 1) -> np.ndarray:
    """A list of [x, y] (or [t, x, y]) finite numbers -> read-only float array (k, width)."""
    if isinstance(value, np.ndarray):
        value = value.tolist()
    if not isinstance(value, list | tuple) or len(value) < min_count:
        raise ConfigError(key, value, f"must be a list of at least {min_count} [{width} numbers]")
    rows = []
    for i, p in enumerate(value):
        if not isinstance(p, list | tuple) or len(p) != width:
            raise ConfigError(f"{key}[{i}]", p, f"must be a list of {width} numbers")
        rows.append([_real(f"{key}[{i}]", c) for c in p])
    arr = np.array(rows, dtype=float).reshape(-1, width)
    arr.flags.writeable = False
    return arr


def _polygon(key: str, value: Any) -> Polygon:
    """A simple polygon from a ring of [x, y] vertices (closing vertex optional)."""
    if isinstance(value, Polygon):
        poly = value
    else:
        pts = _points(key, value, 2, 3)
        poly = Polygon(pts)
    if poly.is_empty or poly.convex_hull.area <= 0.0:
        raise ConfigError(key, _short(value), "polygon has no area")
    if not poly.is_valid:
        raise ConfigError(key, _short(value), f"invalid polygon ({explain_validity(poly)})")
    if poly.is_empty or poly.area <= 0.0:
        raise ConfigError(key, _short(value), "polygon has no area")
    return shapely.normalize(poly)


def _short(value: Any) -> Any:
    """Keep one-line error messages short for big values."""
    text = repr(value)
    return value if len(text) <= 120 else text[:117] + "..."


def _readonly(arr: np.ndarray) -> np.ndarray:
    arr = np.array(arr, dtype=float)
    arr.flags.writeable = False
    return arr


# ----------------------------------------------------------------------------- sections
@dataclass(frozen=True)
class BoundarySpec:
    """Field-model boundary: dirichlet (value), neumann (flux dρ/dn), robin (dρ/dn = c1 + c2·ρ)."""

    kind: str = "neumann"
    value: float = 0.0
    flux: float = 0.0
    c1: float = 0.0
    c2: float = 0.0

    def __post_init__(self) -> None:
        _choice("model.boundary.kind", self.kind, BOUNDARY_KINDS)
        for name in ("value", "flux", "c1", "c2"):
            _real(f"model.boundary.{name}", getattr(self, name))

    def parameters(self) -> tuple[str, ...]:
        """The keys that mean something for this kind."""
        return {"dirichlet": ("value",), "neumann": ("flux",), "robin": ("c1", "c2")}[self.kind]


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
        a = _real("model.alpha", self.alpha)
        if not 0.0 < a <= 1.0:
            raise ConfigError("model.alpha", self.alpha, "must be in (0, 1]")
        b = _real("model.beta", self.beta)
        if not 1.0 < b <= 2.0:
            raise ConfigError("model.beta", self.beta, "must be in (1, 2]")
        _positive("model.diffusivity", self.diffusivity)
        if not isinstance(self.boundary, BoundarySpec):
            raise ConfigError("model.boundary", self.boundary, "must be a table")
        _integer("model.nx", self.nx, 4, 4096)
        _integer("model.ny", self.ny, 4, 4096)
        _positive("model.dt", self.dt)
        _choice("model.history", self.history, HISTORY_KINDS)
        tol = _positive("model.tolerance", self.tolerance)
        if tol >= 1e-2:
            raise ConfigError("model.tolerance", self.tolerance, "must be < 1e-2")
        _nonneg("model.initial", self.initial)
        bd = self.boundary
        if b < 2.0 and not (bd.kind == "dirichlet" and bd.value == 0.0):
            raise ConfigError(
                "model.boundary.kind",
                bd.kind if bd.kind != "dirichlet" else f"dirichlet {bd.value!r}",
                f"the Riesz operator (beta = {b!r} < 2) needs zero density outside the field: "
                "use kind = 'dirichlet', value = 0",
            )


@dataclass(frozen=True, eq=False)
class FieldSpec:
    """Field polygon and no-spray zones in local metres; the metre/second <-> model scales."""

    polygon: Polygon
    no_spray: tuple[Polygon, ...] = ()
    scale_m: float = 1.0
    time_scale_s: float = 1.0
    origin: GeoOrigin | None = None

    def __post_init__(self) -> None:
        _polygon("field.polygon", self.polygon)
        for i, zone in enumerate(self.no_spray):
            _polygon(f"field.no_spray[{i}]", zone)
            if not zone.intersects(self.polygon):
                raise ConfigError(f"field.no_spray[{i}]", _short(zone.wkt), "outside the field")
        _positive("field.scale_m", self.scale_m)
        _positive("field.time_scale_s", self.time_scale_s)
        if self.origin is not None and not isinstance(self.origin, GeoOrigin):
            raise ConfigError("field.origin", self.origin, "must be a GeoOrigin")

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


def _rate_function(key: str, spec: Any) -> tuple[str, Callable[[float], float]]:
    """Rate of a source from an expression string or a named form table -> (description, f(t))."""
    if isinstance(spec, str):
        try:
            expr = Expression(spec, ("t",))
        except ExpressionError as exc:
            raise ConfigError(key, spec, str(exc)) from None
        return spec, expr
    if not isinstance(spec, Mapping):
        raise ConfigError(key, spec, "must be an expression of t (string) or a table with 'form'")
    spec = dict(spec)
    form = _choice(f"{key}.form", spec.pop("form", None), RATE_FORMS)
    allowed = {
        "constant": ("value",),
        "exp_decay": ("amplitude", "decay"),
        "pulse": ("amplitude", "start", "stop"),
    }[form]
    for k in spec:
        if k not in allowed:
            raise ConfigError(
                f"{key}.{k}",
                spec[k],
                f"unknown key for form {form!r} (known: {', '.join(allowed)})",
            )
    vals = {}
    for k in allowed:
        if k not in spec:
            raise ConfigError(f"{key}.{k}", None, f"required for form {form!r}")
        vals[k] = _real(f"{key}.{k}", spec[k])
    if form == "constant":
        c = vals["value"]
        return f"{c!r}", NamedRate(form, (c,))
    if form == "exp_decay":
        a, lam = vals["amplitude"], vals["decay"]
        return f"{a!r}*exp(-{lam!r}*t)", NamedRate(form, (a, lam))
    a, t0, t1 = vals["amplitude"], vals["start"], vals["stop"]
    if t1 <= t0:
        raise ConfigError(f"{key}.stop", t1, "must be > start")
    return f"pulse({a!r}, {t0!r}, {t1!r})", NamedRate(form, (a, t0, t1))


@dataclass(frozen=True)
class NamedRate:
    """A named rate form (picklable, unlike a closure): constant(value), exp_decay(amplitude,
    decay) = A e^(-decay t), pulse(amplitude, start, stop) = A on [start, stop), else 0."""

    form: str
    args: tuple[float, ...]

    def __call__(self, t: float) -> float:
        if self.form == "constant":
            return self.args[0]
        if self.form == "exp_decay":
            return self.args[0] * math.exp(-self.args[1] * t)
        a, t0, t1 = self.args
        return a if t0 <= t < t1 else 0.0


def _thaw(value: Any) -> Any:
    """A deep mutable copy: mappings -> dicts, tuples/lists -> lists."""
    if isinstance(value, Mapping):
        return {k: _thaw(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_thaw(v) for v in value]
    return value


def _deep_freeze(value: Any) -> Any:
    """Nested dicts -> FrozenMapping, lists -> tuples (the mission's raw tree stays read-only)."""
    if isinstance(value, Mapping):
        return FrozenMapping({k: _deep_freeze(v) for k, v in value.items()})
    if isinstance(value, list | tuple):
        return tuple(_deep_freeze(v) for v in value)
    return value


class FrozenMapping(Mapping):
    """A read-only, picklable mapping (MappingProxyType cannot be pickled)."""

    __slots__ = ("_data",)

    def __init__(self, data: Mapping[str, Any] = ()) -> None:
        object.__setattr__(self, "_data", dict(data))

    def __getitem__(self, key: str) -> Any:
        return self._data[key]

    def __iter__(self):
        return iter(self._data)

    def __len__(self) -> int:
        return len(self._data)

    def __repr__(self) -> str:
        return f"FrozenMapping({self._data!r})"

    def __setattr__(self, name: str, value: Any) -> None:
        raise AttributeError("FrozenMapping is read-only")

    def __reduce__(self):
        return (FrozenMapping, (self._data,))


@dataclass(frozen=True, eq=False)
class SourceSpec:
    """A point source in model units: path rows (t, x, y) interpolated linearly, rate(t) >= 0.

    Before the first path time the source sits at the first point, after the last at the last.
    """

    path_model: np.ndarray
    rate_spec: Any = 0.0
    _rate: Callable[[float], float] = field(init=False, repr=False)
    rate_text: str = field(init=False)

    def __post_init__(self) -> None:
        path = _points("sources.path", self.path_model, 3, 1)
        if np.any(np.diff(path[:, 0]) <= 0.0):
            raise ConfigError("sources.path", _short(path.tolist()), "times must increase")
        object.__setattr__(self, "path_model", path)
        spec = self.rate_spec
        if isinstance(spec, int | float) and not isinstance(spec, bool):
            spec = {"form": "constant", "value": spec}
        text, fn = _rate_function("sources.rate", spec)
        object.__setattr__(self, "rate_text", text)
        object.__setattr__(self, "_rate", fn)

    def position(self, t_model: float) -> tuple[float, float]:
        """Source position (model units) at model time t."""
        p = self.path_model
        return float(np.interp(t_model, p[:, 0], p[:, 1])), float(np.interp(t_model, p[:, 0], p[:, 2]))

    def rate(self, t_model: float) -> float:
        """Deposit rate (model amount per model time unit) at model time t."""
        try:
            return float(self._rate(t_model))
        except ExpressionError as exc:
            raise ConfigError("sources.rate", self.rate_text, str(exc)) from None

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

    def __post_init__(self) -> None:
        object.__setattr__(self, "positions_m", _points("sensors.positions", self.positions_m))
        _nonneg("sensors.noise_std", self.noise_std)
        _positive("sensors.period_s", self.period_s)
        _boolean("sensors.collocated", self.collocated)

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

    def __post_init__(self) -> None:
        _integer("vehicles.count", self.count, 1, 256)
        init = _points("vehicles.initial_m", self.initial_m)
        if len(init) != self.count:
            raise ConfigError(
                "vehicles.initial_m",
                _short(init.tolist()),
                f"needs {self.count} positions (vehicles.count)",
            )
        object.__setattr__(self, "initial_m", init)
        if self.order not in (1, 2) or isinstance(self.order, bool):
            raise ConfigError("vehicles.order", self.order, "must be 1 or 2")
        _positive("vehicles.kp", self.kp)
        _nonneg("vehicles.kv", self.kv)
        _positive("vehicles.max_speed_m_s", self.max_speed_m_s)
        _positive("vehicles.max_accel_m_s2", self.max_accel_m_s2)
        _nonneg("vehicles.spray_max_rate", self.spray_max_rate)
        _nonneg("vehicles.payload", self.payload)
        _positive("vehicles.footprint_radius_m", self.footprint_radius_m)
        _positive("vehicles.altitude_m", self.altitude_m)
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
    start_t: float = 0.0
    goal_period: float = 0.1
    coverage: str = "centralized"
    initial_radius: float = 0.05
    delta_r: float = 0.02
    swath_m: float = 1.0
    motion: str = "cvt"
    radius_rule: str = "exact"

    def __post_init__(self) -> None:
        law = _string("control.law", self.law)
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
        _nonneg("control.start_t", self.start_t)
        _positive("control.goal_period", self.goal_period)
        _choice("control.coverage", self.coverage, COVERAGE_KINDS)
        _positive("control.initial_radius", self.initial_radius)
        _positive("control.delta_r", self.delta_r)
        _positive("control.swath_m", self.swath_m)
        _choice("control.motion", self.motion, MOTION_KINDS)
        _choice("control.radius_rule", self.radius_rule, RADIUS_RULES)


@dataclass(frozen=True)
class RunSpec:
    """How long to run (seconds), which outputs to write, the random seed for sensor noise."""

    t_end: float = 1.0
    outputs: tuple[str, ...] = OUTPUT_NAMES
    seed: int = 0

    def __post_init__(self) -> None:
        _positive("run.t_end", self.t_end)
        if not isinstance(self.outputs, tuple):
            raise ConfigError("run.outputs", self.outputs, "must be a list of names")
        for i, name in enumerate(self.outputs):
            _choice(f"run.outputs[{i}]", name, OUTPUT_NAMES)
        _integer("run.seed", self.seed, 0, 2**63 - 1)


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

    def __post_init__(self) -> None:
        f = self.field
        inside = f.contains_m(self.vehicles.initial_m)
        if not inside.all():
            i = int(np.argmin(inside))
            raise ConfigError(
                f"vehicles.initial_m[{i}]",
                self.vehicles.initial_m[i].tolist(),
                "outside the field polygon",
            )
        self._check_paths()
        inside = f.contains_m(self.sensors.positions_m)
        if not inside.all():
            i = int(np.argmin(inside))
            raise ConfigError(
                f"sensors.positions[{i}]",
                self.sensors.positions_m[i].tolist(),
                "outside the field polygon",
            )
        for i, s in enumerate(self.sources):
            p = s.path_model[:, 1:]
            tol = 1e-9
            if np.any(p < -tol) or np.any(p[:, 0] > f.width + tol) or np.any(p[:, 1] > f.height + tol):
                raise ConfigError(
                    f"sources[{i}].path",
                    _short(f.to_metres(p).tolist()),
                    "outside the field's bounding box",
                )
        dt_s = self.model.dt * f.time_scale_s
        if self.run.t_end < dt_s:
            raise ConfigError("run.t_end", self.run.t_end, f"shorter than one model step ({dt_s} s)")
        if self.control.goal_period < dt_s * (1 - 1e-9):
            raise ConfigError(
                "control.goal_period",
                self.control.goal_period,
                f"shorter than one model step ({dt_s} s)",
            )
        if self.control.start_t > self.run.t_end:
            raise ConfigError("control.start_t", self.control.start_t, "after run.t_end")
        t_end = f.t_model(self.run.t_end)
        for i, s in enumerate(self.sources):
            for t in np.linspace(0.0, t_end, 65):
                try:
                    r = s.rate(float(t))
                except ConfigError as exc:
                    raise ConfigError(f"sources[{i}].rate", s.rate_text, exc.reason) from None
                if not (math.isfinite(r) and r >= 0.0):
                    raise ConfigError(
                        f"sources[{i}].rate",
                        s.rate_text,
                        f"must be finite and >= 0 (is {r!r} at model t={t:g})",
                    )

    def _check_paths(self) -> None:
        """vehicles.paths_m: required by control.motion = "path"; every waypoint inside the field."""
        paths = self.vehicles.paths_m
        if paths is None:
            if self.control.motion == "path":
                raise ConfigError("vehicles.paths_m", None, "is required when control.motion = 'path'")
            return
        for i, path in enumerate(paths):
            inside = self.field.contains_m(path)
            if not inside.all():
                j = int(np.argmin(inside))
                raise ConfigError(
                    f"vehicles.paths_m[{i}][{j}]", path[j].tolist(), "outside the field polygon"
                )

    @property
    def t_end_model(self) -> float:
        """run.t_end in model time units."""
        return self.field.t_model(self.run.t_end)

    def to_toml(self) -> str:
        """The mission as TOML text (from `raw`, file paths made absolute); loads back equal."""
        return dumps_toml(self.raw)


# ----------------------------------------------------------------------------- table reading
class _Table:
    """Reads keys of one TOML table, remembering which were used, so leftovers can be rejected."""

    def __init__(self, data: Any, path: str) -> None:
        if not isinstance(data, Mapping):
            raise ConfigError(path, _short(data), "must be a table")
        self.data = dict(data)
        self.path = path
        self.used: set[str] = set()

    def key(self, name: str) -> str:
        return f"{self.path}.{name}" if self.path else name

    def has(self, name: str) -> bool:
        return name in self.data

    def get(self, name: str, default: Any = None, required: bool = False) -> Any:
        self.used.add(name)
        if name not in self.data:
            if required:
                raise ConfigError(self.key(name), None, "is required")
            return default
        return self.data[name]

    def done(self) -> None:
        extra = [k for k in self.data if k not in self.used]
        if extra:
            known = ", ".join(sorted(self.used))
            raise ConfigError(
                self.key(extra[0]),
                _short(self.data[extra[0]]),
                f"unknown key (known here: {known})",
            )


def _wrap(prefix_from: str, prefix_to: str, fn: Callable[[], Any]) -> Any:
    """Run fn; rename a ConfigError key starting with prefix_from (e.g. add a list index)."""
    try:
        return fn()
    except ConfigError as exc:
        if exc.key.startswith(prefix_from):
            raise ConfigError(prefix_to + exc.key[len(prefix_from) :], exc.value, exc.reason) from None
        raise


def _read_geojson(key: str, path: Path, origin: GeoOrigin) -> tuple[Polygon, list[Polygon]]:
    """GeoJSON (WGS84 lon/lat) -> field polygon and no-spray zones in local metres.

    Accepts a Polygon geometry, a Feature, or a FeatureCollection whose polygons are the field
    (properties.role "field" or absent; exactly one) and no-spray zones (role "no-spray").
    """
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
    except OSError as exc:
        raise ConfigError(key, str(path), f"cannot read: {exc.strerror}") from None
    except json.JSONDecodeError as exc:
        raise ConfigError(key, str(path), f"not JSON: {exc.msg} at line {exc.lineno}") from None

    def ring(geom: Any, where: str) -> Polygon:
        if not isinstance(geom, Mapping) or geom.get("type") != "Polygon":
            raise ConfigError(key, str(path), f"{where}: geometry must be a GeoJSON Polygon")
        coords = geom.get("coordinates")
        if not isinstance(coords, list) or not coords or not isinstance(coords[0], list):
            raise ConfigError(key, str(path), f"{where}: Polygon needs coordinates [[lon, lat], ...]")
        rings = []
        for r in coords:
            pts = []
            for c in r:
                if (
                    not isinstance(c, list)
                    or len(c) < 2
                    or not all(isinstance(v, int | float) and not isinstance(v, bool) for v in c)
                ):
                    raise ConfigError(key, str(path), f"{where}: bad position {c!r}")
                lon, lat = float(c[0]), float(c[1])
                if not (
                    math.isfinite(lon) and math.isfinite(lat) and -180 <= lon <= 180 and -90 <= lat <= 90
                ):
                    raise ConfigError(key, str(path), f"{where}: position {c!r} is not lon/lat")
                e, n, _ = origin.to_enu(lat, lon, origin.alt_m)
                pts.append((e, n))
            if len(pts) < 4:
                raise ConfigError(key, str(path), f"{where}: a ring needs at least 4 positions")
            rings.append(pts)
        poly = Polygon(rings[0], rings[1:])
        try:
            return _polygon(key, poly)
        except ConfigError as exc:
            raise ConfigError(key, str(path), f"{where}: {exc.reason}") from None

    if not isinstance(doc, Mapping):
        raise ConfigError(key, str(path), "GeoJSON must be an object")
    kind = doc.get("type")
    if kind == "Polygon":
        return ring(doc, "geometry"), []
    if kind == "Feature":
        return ring(doc.get("geometry"), "feature"), []
    if kind != "FeatureCollection" or not isinstance(doc.get("features"), list):
        raise ConfigError(key, str(path), "must be a Polygon, Feature or FeatureCollection")
    fields, zones = [], []
    for i, feat in enumerate(doc["features"]):
        if not isinstance(feat, Mapping) or feat.get("type") != "Feature":
            raise ConfigError(key, str(path), f"features[{i}] is not a Feature")
        props = feat.get("properties") or {}
        role = props.get("role", "field") if isinstance(props, Mapping) else "field"
        poly = ring(feat.get("geometry"), f"features[{i}]")
        if role == "field":
            fields.append(poly)
        elif role == "no-spray":
            zones.append(poly)
        else:
            raise ConfigError(
                key,
                str(path),
                f"features[{i}].properties.role {role!r} must be 'field' or 'no-spray'",
            )
    if len(fields) != 1:
        raise ConfigError(key, str(path), f"needs exactly one field polygon, found {len(fields)}")
    return fields[0], zones


def _origin(t: _Table) -> GeoOrigin | None:
    data = t.get("origin")
    if data is None:
        return None
    o = _Table(data, t.key("origin"))
    lat = _real(o.key("lat_deg"), o.get("lat_deg", required=True))
    lon = _real(o.key("lon_deg"), o.get("lon_deg", required=True))
    alt = _real(o.key("alt_m"), o.get("alt_m", 0.0))
    o.done()
    if not -90.0 <= lat <= 90.0:
        raise ConfigError(o.key("lat_deg"), lat, "must be a latitude in [-90, 90]")
    if not -180.0 <= lon <= 180.0:
        raise ConfigError(o.key("lon_deg"), lon, "must be a longitude in [-180, 180]")
    return GeoOrigin(lat, lon, alt)


def _resolve(base: Path, key: str, value: Any) -> Path:
    p = Path(_string(key, value)).expanduser()
    return p if p.is_absolute() else (base / p)


def _field(data: Any, base: Path, raw: dict) -> FieldSpec:
    t = _Table(data, "field")
    origin = _origin(t)
    has_poly, has_geo = t.has("polygon_m"), t.has("geojson")
    if has_poly == has_geo:
        raise ConfigError("field", "polygon_m/geojson", "give exactly one of polygon_m or geojson")
    zones: list[Polygon] = []
    if has_geo:
        if origin is None:
            raise ConfigError("field.origin", None, "is required with field.geojson")
        gpath = _resolve(base, "field.geojson", t.get("geojson"))
        raw["field"]["geojson"] = str(gpath.resolve())
        poly, zones = _read_geojson("field.geojson", gpath, origin)
    else:
        poly = _polygon("field.polygon_m", t.get("polygon_m"))
    ns = t.get("no_spray_m", [])
    if not isinstance(ns, list):
        raise ConfigError("field.no_spray_m", _short(ns), "must be a list of polygons")
    for i, zone in enumerate(zones):
        if not zone.intersects(poly):
            raise ConfigError("field.geojson", str(gpath), f"no-spray zone {i} is outside the field")
    for i, z in enumerate(ns):
        zone = _polygon(f"field.no_spray_m[{i}]", z)
        if not zone.intersects(poly):
            raise ConfigError(f"field.no_spray_m[{i}]", _short(z), "outside the field")
        zones.append(zone)
    scale = t.get("scale_m", 1.0)
    tscale = t.get("time_scale_s", 1.0)
    t.done()
    return _wrap(
        "field.no_spray",
        "field.no_spray",
        lambda: FieldSpec(
            poly,
            tuple(zones),
            _positive("field.scale_m", scale),
            _positive("field.time_scale_s", tscale),
            origin,
        ),
    )


def _model(data: Any) -> ModelSpec:
    t = _Table(data if data is not None else {}, "model")
    bdata = t.get("boundary", {"kind": "neumann"})
    b = _Table(bdata, "model.boundary")
    kind = _choice("model.boundary.kind", b.get("kind", required=True), BOUNDARY_KINDS)
    params = {"dirichlet": ("value",), "neumann": ("flux",), "robin": ("c1", "c2")}[kind]
    bvals = {p: _real(b.key(p), b.get(p, 0.0)) for p in params}
    b.done()
    boundary = BoundarySpec(kind, **bvals)
    defaults = ModelSpec()
    kw = {}
    for name in (
        "alpha",
        "beta",
        "diffusivity",
        "nx",
        "ny",
        "dt",
        "history",
        "tolerance",
        "initial",
    ):
        kw[name] = t.get(name, getattr(defaults, name))
    t.done()
    return ModelSpec(boundary=boundary, **kw)


def _sources(data: Any, fspec: FieldSpec) -> tuple[SourceSpec, ...]:
    if data is None:
        return ()
    if not isinstance(data, list):
        raise ConfigError("sources", _short(data), "must be an array of tables [[sources]]")
    out = []
    for i, item in enumerate(data):
        key = f"sources[{i}]"
        t = _Table(item, key)
        has_pos, has_path = t.has("position_m"), t.has("path")
        if has_pos == has_path:
            raise ConfigError(key, _short(item), "give exactly one of position_m or path")
        if has_pos:
            p = _points(t.key("position_m"), [t.get("position_m")], 2, 1)
            pm = fspec.to_model(p)
            path = np.array([[0.0, pm[0, 0], pm[0, 1]]])
        else:
            pts = _points(t.key("path"), t.get("path"), 3, 1)
            if np.any(np.diff(pts[:, 0]) <= 0.0):
                raise ConfigError(t.key("path"), _short(pts.tolist()), "times must increase")
            path = np.column_stack([pts[:, 0] / fspec.time_scale_s, fspec.to_model(pts[:, 1:])])
        xy = path[:, 1:]
        tol = 1e-9
        if np.any(xy < -tol) or np.any(xy[:, 0] > fspec.width + tol) or np.any(xy[:, 1] > fspec.height + tol):
            pkey = t.key("position_m" if has_pos else "path")
            raise ConfigError(pkey, _short(t.data[pkey.rsplit(".", 1)[1]]), "outside the field")
        rate = t.get("rate", required=True)
        t.done()
        src = _wrap("sources.", f"{key}.", lambda path=path, rate=rate: SourceSpec(path, rate))
        out.append(src)
    return tuple(out)


def _read_csv_positions(key: str, path: Path) -> np.ndarray:
    """CSV of sensor positions: columns x_m,y_m (a header row naming them is optional)."""
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as exc:
        raise ConfigError(key, str(path), f"cannot read: {exc.strerror}") from None
    rows = [r for r in csv.reader(text.splitlines()) if r and any(c.strip() for c in r)]
    if rows and rows[0][0].strip().lower() in ("x", "x_m", "east_m"):
        rows = rows[1:]
    pts = []
    for i, r in enumerate(rows):
        try:
            x, y = float(r[0]), float(r[1])
        except (ValueError, IndexError):
            raise ConfigError(key, str(path), f"row {i + 1}: {','.join(r)!r} is not x_m,y_m") from None
        if not (math.isfinite(x) and math.isfinite(y)):
            raise ConfigError(key, str(path), f"row {i + 1}: not finite")
        pts.append((x, y))
    if not pts:
        raise ConfigError(key, str(path), "no positions")
    return np.array(pts, dtype=float)


def sensor_mesh(polygon: Polygon, n: int, m: int) -> np.ndarray:
    """n x m sensors evenly inside the polygon's bounding box, x_k = minx + k*W/(n+1), k = 1..n
    (the paper's 29 x 29 at k/30 in (0,1)^2), keeping those inside the polygon; x varies fastest.
    """
    minx, miny, maxx, maxy = polygon.bounds
    xs = minx + (maxx - minx) * np.arange(1, n + 1) / (n + 1)
    ys = miny + (maxy - miny) * np.arange(1, m + 1) / (m + 1)
    gx, gy = np.meshgrid(xs, ys, indexing="xy")
    pts = np.column_stack([gx.ravel(), gy.ravel()])
    keep = shapely.covers(polygon, shapely.points(pts))
    return pts[keep]


def _sensors(data: Any, fspec: FieldSpec, base: Path, raw: dict) -> SensorSpec:
    t = _Table(data if data is not None else {}, "sensors")
    has_mesh, has_csv = t.has("mesh"), t.has("csv")
    if has_mesh == has_csv:
        raise ConfigError("sensors", "mesh/csv", "give exactly one of mesh or csv")
    mesh = None
    csv_name = None
    if has_mesh:
        mv = t.get("mesh")
        if not isinstance(mv, list) or len(mv) != 2:
            raise ConfigError("sensors.mesh", _short(mv), "must be [n, m]")
        mesh = (
            _integer("sensors.mesh[0]", mv[0], 1, 1000),
            _integer("sensors.mesh[1]", mv[1], 1, 1000),
        )
        pos = sensor_mesh(fspec.polygon, *mesh)
        if len(pos) == 0:
            raise ConfigError("sensors.mesh", mv, "no mesh point falls inside the field")
    else:
        cpath = _resolve(base, "sensors.csv", t.get("csv"))
        raw["sensors"]["csv"] = str(cpath.resolve())
        csv_name = str(cpath)
        pos = _read_csv_positions("sensors.csv", cpath)
        inside = fspec.contains_m(pos)
        if not inside.all():
            row = int(np.argmin(inside))
            raise ConfigError(
                "sensors.csv", str(cpath), f"row {row + 1}: {pos[row].tolist()} is outside the field polygon"
            )
    kw = {k: t.get(k, d) for k, d in (("noise_std", 0.0), ("period_s", 0.1), ("collocated", False))}
    t.done()
    return SensorSpec(pos, mesh=mesh, csv=csv_name, **kw)


def _vehicles(data: Any) -> VehicleSpec:
    t = _Table(data if data is not None else {}, "vehicles")
    kw = {}
    for name in (
        "count",
        "initial_m",
        "order",
        "kp",
        "kv",
        "max_speed_m_s",
        "max_accel_m_s2",
        "spray_max_rate",
        "payload",
        "footprint_radius_m",
        "altitude_m",
        "paths_m",
    ):
        required = name in ("count", "initial_m")
        if t.has(name) or required:
            kw[name] = t.get(name, required=required)
        else:
            t.used.add(name)
    t.done()
    return VehicleSpec(**kw)


def _control(data: Any) -> ControlSpec:
    t = _Table(data if data is not None else {}, "control")
    kw = {}
    for name in (
        "law",
        "params",
        "start_t",
        "goal_period",
        "coverage",
        "initial_radius",
        "delta_r",
        "swath_m",
        "motion",
        "radius_rule",
    ):
        if t.has(name):
            kw[name] = t.get(name)
        t.used.add(name)
    t.done()
    return ControlSpec(**kw)


def _run(data: Any) -> RunSpec:
    t = _Table(data if data is not None else {}, "run")
    kw: dict[str, Any] = {}
    for name in ("t_end", "outputs", "seed"):
        if t.has(name):
            kw[name] = t.get(name)
        t.used.add(name)
    t.done()
    if "outputs" in kw:
        if not isinstance(kw["outputs"], list):
            raise ConfigError("run.outputs", kw["outputs"], "must be a list of names")
        kw["outputs"] = tuple(kw["outputs"])
    return RunSpec(**kw)


# ----------------------------------------------------------------------------- overrides
_SEGMENT = re.compile(r"([^.\[\]]+)|\[(\d+)\]")


def _split_key(key: str) -> list[str | int]:
    """'sources[0].rate' or 'sources.0.rate' -> ['sources', 0, 'rate']."""
    parts: list[str | int] = []
    for name, index in _SEGMENT.findall(key):
        if index:
            parts.append(int(index))
        elif name.isdigit():
            parts.append(int(name))
        else:
            parts.append(name.strip())
    return parts


def parse_override(text: str) -> tuple[str, Any]:
    """'model.alpha=0.8' -> ('model.alpha', 0.8). The value is read as a TOML value; a bare word
    that is not valid TOML (e.g. `control.law=lawnmower`) is taken as a string."""
    if not isinstance(text, str) or "=" not in text:
        raise ConfigError("--set", text, "must be key.path=value")
    key, value = (s.strip() for s in text.split("=", 1))
    if not key or not _split_key(key):
        raise ConfigError("--set", text, "empty key path")
    try:
        parsed = tomllib.loads(f"v = {value}")["v"]
    except tomllib.TOMLDecodeError:
        parsed = value
    return key, parsed


def apply_overrides(tree: dict, overrides: Iterable[str]) -> dict:
    """Return a deep copy of `tree` with each 'key.path=value' set (tables created as needed)."""
    out = _thaw(tree)  # a deep, mutable copy
    for text in overrides:
        key, value = parse_override(text)
        parts = _split_key(key)
        node: Any = out
        for depth, part in enumerate(parts):
            last = depth == len(parts) - 1
            here = key if last else ".".join(str(p) for p in parts[: depth + 1])
            if isinstance(part, int):
                if not isinstance(node, list) or not -len(node) <= part < len(node):
                    raise ConfigError(here, part, "no such list element")
                if last:
                    node[part] = value
                else:
                    node = node[part]
            else:
                if not isinstance(node, dict):
                    raise ConfigError(here, _short(node), "is not a table")
                if last:
                    node[part] = value
                else:
                    node = node.setdefault(part, {} if not isinstance(parts[depth + 1], int) else [])
    return out


# ----------------------------------------------------------------------------- loading
_TOP_KEYS = (
    "name",
    "description",
    "field",
    "model",
    "sources",
    "sensors",
    "vehicles",
    "control",
    "run",
)


def mission_from_dict(
    tree: Mapping[str, Any],
    *,
    base: Path | str = ".",
    path: Path | None = None,
    overrides: Iterable[str] = (),
) -> Mission:
    """Build a validated Mission from a TOML tree (relative file names resolved against `base`)."""
    raw = apply_overrides(dict(tree), overrides)
    base = Path(base)
    top = _Table(raw, "")
    name = _string("name", top.get("name", path.stem if path else "mission"))
    description = _string("description", top.get("description", ""))
    fspec = _field(top.get("field", required=True), base, raw)
    model = _model(top.get("model"))
    sources = _sources(top.get("sources"), fspec)
    sensors = _sensors(top.get("sensors", required=True), fspec, base, raw)
    vehicles = _vehicles(top.get("vehicles", required=True))
    control = _control(top.get("control"))
    run = _run(top.get("run"))
    top.done()
    return Mission(
        name,
        fspec,
        model,
        sources,
        sensors,
        vehicles,
        control,
        run,
        description=description,
        path=path,
        raw=_deep_freeze(raw),
    )


def load_mission(path: str | Path, overrides: Iterable[str] = ()) -> Mission:
    """Read a mission TOML file, apply 'key.path=value' overrides, validate -> Mission.

    Raises ConfigError(key_path, value, reason) on any problem (its str() is one line)."""
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except OSError as exc:
        raise ConfigError("mission", str(p), f"cannot read: {exc.strerror}") from None
    try:
        tree = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError("mission", str(p), f"not valid TOML: {exc}") from None
    return mission_from_dict(tree, base=p.parent, path=p, overrides=tuple(overrides))


def loads_mission(text: str, *, base: Path | str = ".", overrides: Iterable[str] = ()) -> Mission:
    """Like load_mission, from TOML text."""
    try:
        tree = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError("mission", "<text>", f"not valid TOML: {exc}") from None
    return mission_from_dict(tree, base=base, overrides=tuple(overrides))


# ----------------------------------------------------------------------------- TOML writing
def _toml_value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if math.isnan(v):
            return "nan"
        if math.isinf(v):
            return "inf" if v > 0 else "-inf"
        return repr(v)
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, list | tuple):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    if isinstance(v, Mapping):
        return "{" + ", ".join(f"{_toml_key(k)} = {_toml_value(x)}" for k, x in v.items()) + "}"
    raise TypeError(f"cannot write {type(v).__name__} to TOML")


def _toml_key(k: str) -> str:
    return k if re.fullmatch(r"[A-Za-z0-9_-]+", k) else json.dumps(k)


def _is_table_array(v: Any) -> bool:
    return isinstance(v, list | tuple) and bool(v) and all(isinstance(x, Mapping) for x in v)


def dumps_toml(tree: Mapping[str, Any], _prefix: str = "") -> str:
    """A small TOML writer for mission trees (tables, arrays of tables, scalars, inline arrays)."""
    lines = []
    for k, v in tree.items():
        if not isinstance(v, Mapping) and not _is_table_array(v):
            lines.append(f"{_toml_key(k)} = {_toml_value(v)}")
    for k, v in tree.items():
        name = f"{_prefix}{_toml_key(k)}"
        if isinstance(v, Mapping):
            lines.append(f"\n[{name}]")
            lines.append(dumps_toml(v, name + "."))
        elif _is_table_array(v):
            for item in v:
                lines.append(f"\n[[{name}]]")
                lines.append(dumps_toml(item, name + "."))
    return "\n".join(line for line in lines if line != "")
