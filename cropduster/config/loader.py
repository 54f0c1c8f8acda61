"""TOML tree -> validated Mission: reads each table, rejects unknown keys by name (an old key by
its new name), and builds the specs, which do the checking. A spec that holds converted values
(a source path in model units, GeoJSON zones, CSV positions) is told where they were written
(config.checks.Written), so its errors name the key and value as written."""

from __future__ import annotations

import dataclasses
import tomllib
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

import numpy as np
from shapely.geometry import Polygon

from cropduster.config.checks import Written, check_points, check_polygon, shorten
from cropduster.config.frozen import deep_freeze
from cropduster.config.gis import GIS_KEYS, field_from_file
from cropduster.config.overrides import apply_overrides
from cropduster.config.product import (
    SPRAYER_KEYS,
    physical_team,
    read_operator,
    read_product,
    read_sprayer,
)
from cropduster.config.readers import (
    MAX_MISSION_BYTES,
    MAX_SIDE_FILE_BYTES,
    read_csv_positions,
    read_geojson,
    read_text,
    sensor_mesh,
)
from cropduster.config.refill import read_refill
from cropduster.config.registry_csv import parse_registry
from cropduster.config.specs import (
    RENAMED_KEYS,
    BoundarySpec,
    FieldSpec,
    Mission,
    ModelSpec,
    PlanSpec,
    RunSpec,
    SensorSpec,
    SourceSpec,
)
from cropduster.config.team import ControlSpec, VehicleSpec
from cropduster.errors import ConfigError, RenamedKeyError
from cropduster.geo import GeoOrigin
from cropduster.validate import integer, real, string
from cropduster.weather.spec import WEATHER_VEHICLE_KEYS, read_weather


class _Table:
    """Reads keys of one TOML table, remembering which were used, so leftovers can be rejected."""

    def __init__(self, data: Any, path: str) -> None:
        if not isinstance(data, Mapping):
            raise ConfigError(path, shorten(data), "must be a table")
        self.data = dict(data)
        self.path = path
        self.used: set[str] = set()

    def key(self, name: str) -> str:
        """The full key path of a key of this table."""
        return f"{self.path}.{name}" if self.path else name

    def has(self, name: str) -> bool:
        """Whether the table holds `name`."""
        return name in self.data

    def get(self, name: str, default: Any = None, required: bool = False) -> Any:
        """The value of `name` (marked as used), `default` if absent, or ConfigError if required."""
        self.used.add(name)
        if name not in self.data:
            if required:
                raise ConfigError(self.key(name), None, "is required")
            return default
        return self.data[name]

    def pick(self, names: Iterable[str], required: Iterable[str] = ()) -> dict[str, Any]:
        """The given keys that are present (all marked known; a missing required one is an error)."""
        names, required = tuple(names), set(required)
        self.used.update(names)
        return {n: self.get(n, required=n in required) for n in names if n in self.data or n in required}

    def done(self) -> None:
        """Refuse the keys nobody read: a renamed key by its new name, else by the known keys."""
        extra = [k for k in self.data if k not in self.used]
        for k in extra:
            if self.key(k) in RENAMED_KEYS:
                raise RenamedKeyError(self.key(k), shorten(self.data[k]), *RENAMED_KEYS[self.key(k)])
        if extra:
            known = ", ".join(sorted(self.used))
            raise ConfigError(
                self.key(extra[0]),
                shorten(self.data[extra[0]]),
                f"unknown key (known here: {known})",
            )


def _keys(spec: type, *, but: tuple[str, ...] = ()) -> tuple[str, ...]:
    """A spec's TOML keys: its init fields (a table's keys are its dataclass's field names)."""
    return tuple(f.name for f in dataclasses.fields(spec) if f.init and f.name not in but)


ORIGIN_ALT_M = (-1000.0, 10000.0)  # a field's altitude above mean sea level, m


def _origin(t: _Table) -> GeoOrigin | None:
    """field.origin: the geodetic origin of the local frame, or None."""
    data = t.get("origin")
    if data is None:
        return None
    o = _Table(data, t.key("origin"))
    values = {
        "lat_deg": real(o.key("lat_deg"), o.get("lat_deg", required=True)),
        "lon_deg": real(o.key("lon_deg"), o.get("lon_deg", required=True)),
        "alt_m": real(o.key("alt_m"), o.get("alt_m", 0.0)),
    }
    o.done()
    if not ORIGIN_ALT_M[0] <= values["alt_m"] <= ORIGIN_ALT_M[1]:  # AMSL: the Dead Sea to above Everest
        raise ConfigError(
            o.key("alt_m"), values["alt_m"], f"must be in {ORIGIN_ALT_M[0]:g}..{ORIGIN_ALT_M[1]:g} m"
        )
    try:
        return GeoOrigin(**values)
    except ValueError as exc:  # GeoOrigin says "lat_deg = 95.0: must be a finite latitude in ..."
        name, _, rest = str(exc).partition(" = ")
        if name not in values:
            raise ConfigError(o.path, tuple(values.values()), str(exc)) from None
        raise ConfigError(o.key(name), values[name], rest.partition(": ")[2]) from None


def _resolve(base: Path, key: str, value: Any) -> Path:
    """A side-file path: absolute as written, or relative to the mission's folder."""
    p = Path(string(key, value)).expanduser()
    return p if p.is_absolute() else (base / p)


def _field(data: Any, base: Path, raw: dict[str, Any], water_buffer_m: float = 0.0) -> FieldSpec:
    """[field]: the polygon (polygon_m, geojson or a GIS file) with its no-spray zones, scales
    and origin."""
    t = _Table(data, "field")
    origin = _origin(t)
    has_poly, has_geo, has_file = t.has("polygon_m"), t.has("geojson"), t.has("file")
    if has_poly + has_geo + has_file != 1:
        raise ConfigError("field", "polygon_m/geojson/file", "give exactly one of polygon_m, geojson or file")
    zones: list[Polygon] = []
    gpath = None
    gis = None
    if has_file:  # a farm GIS file: cropduster/config/gis.py
        if origin is None:
            raise ConfigError("field.origin", None, "is required with field.file")
        gis = field_from_file(t.pick(GIS_KEYS), origin, lambda k, v: _resolve(base, k, v), water_buffer_m)
        raw["field"]["file"] = str(_resolve(base, "field.file", t.get("file")).resolve())
        poly, zones = gis.polygon, list(gis.no_spray)
    elif has_geo:
        if origin is None:
            raise ConfigError("field.origin", None, "is required with field.geojson")
        gpath = _resolve(base, "field.geojson", t.get("geojson"))
        raw["field"]["geojson"] = str(gpath.resolve())
        poly, zones = read_geojson("field.geojson", gpath, origin)
    else:
        poly = check_polygon("field.polygon_m", t.get("polygon_m"))
    n_geo = len(zones)
    ns = t.get("no_spray_m", [])
    if not isinstance(ns, list):
        raise ConfigError("field.no_spray_m", shorten(ns), "must be a list of polygons")
    zones += [check_polygon(f"field.no_spray_m[{i}]", z) for i, z in enumerate(ns)]
    scale = t.get("scale_m", 1.0)
    tscale = t.get("time_scale_s", 1.0)
    t.done()
    written = tuple(Written("field.geojson", str(gpath), f"no-spray zone {i} is ") for i in range(n_geo))
    if gis is not None:
        written = tuple(Written("field.file", o, "no-spray zone is ") for o in gis.origins)
    written += tuple(Written(f"field.no_spray_m[{j}]", shorten(z)) for j, z in enumerate(ns))
    name = gis.name if gis is not None else None
    return FieldSpec(poly, tuple(zones), scale, tscale, origin, no_spray_written=written, name=name)


def _model(data: Any) -> ModelSpec:
    """[model]: the model parameters and the boundary table."""
    t = _Table(data if data is not None else {}, "model")
    b = _Table(t.get("boundary", {"kind": "neumann"}), "model.boundary")
    kind = b.get("kind", required=True)
    values = {p: b.get(p, 0.0) for p in BoundarySpec(kind).parameters()}
    b.done()
    boundary = BoundarySpec(kind, **values)
    kw = t.pick(_keys(ModelSpec, but=("boundary",)))
    t.done()
    return ModelSpec(boundary=boundary, **kw)


def _source(i: int, item: Any, fspec: FieldSpec) -> SourceSpec:
    """sources[i]: a fixed position_m or a path of [t_s, x_m, y_m] rows, converted to model units."""
    key = f"sources[{i}]"
    t = _Table(item, key)
    has_pos, has_path = t.has("position_m"), t.has("path")
    if has_pos == has_path:
        raise ConfigError(key, shorten(item), "give exactly one of position_m or path")
    name = "position_m" if has_pos else "path"
    if has_pos:
        pts = check_points(t.key(name), [t.get(name)], 2, 1)
        pm = fspec.to_model(pts)
        path = np.array([[0.0, pm[0, 0], pm[0, 1]]])
    else:
        pts = check_points(t.key(name), t.get(name), 3, 1)
        path = np.column_stack([pts[:, 0] / fspec.time_scale_s, fspec.to_model(pts[:, 1:])])
    rate = t.get("rate", required=True)
    t.done()
    # the spec checks the model-unit path: its errors name the key and value as written
    return SourceSpec(path, rate, index=i, written=Written(t.key(name), shorten(t.data[name])))


def _sources(data: Any, fspec: FieldSpec) -> tuple[SourceSpec, ...]:
    """[[sources]]: every source table in order."""
    if data is None:
        return ()
    if not isinstance(data, list):
        raise ConfigError("sources", shorten(data), "must be an array of tables [[sources]]")
    return tuple(_source(i, item, fspec) for i, item in enumerate(data))


def _sensors(data: Any, fspec: FieldSpec, base: Path, raw: dict[str, Any]) -> SensorSpec:
    """[sensors]: positions from a mesh or a CSV file, and the reading parameters."""
    t = _Table(data if data is not None else {}, "sensors")
    has_mesh, has_csv, has_reg = t.has("mesh"), t.has("csv"), t.has("registry")
    if has_mesh + has_csv + has_reg != 1:
        raise ConfigError("sensors", "mesh/csv/registry", "give exactly one of mesh, csv or registry")
    mesh = None
    csv_name = None
    extra: dict[str, Any] = {}
    if has_reg:
        rpath = _resolve(base, "sensors.registry", t.get("registry"))
        raw["sensors"]["registry"] = str(rpath.resolve())
        text = read_text("sensors.registry", rpath, MAX_SIDE_FILE_BYTES, side_file=True)
        ids, pos, _ = parse_registry(str(rpath), text)
        extra = {"registry": str(rpath), "ids": ids}
    elif has_mesh:
        mv = t.get("mesh")
        if not isinstance(mv, list) or len(mv) != 2:
            raise ConfigError("sensors.mesh", shorten(mv), "must be [n, m]")
        mesh = (
            integer("sensors.mesh[0]", mv[0], 1, 1000),
            integer("sensors.mesh[1]", mv[1], 1, 1000),
        )
        pos = sensor_mesh(fspec.polygon, *mesh)
        if len(pos) == 0:
            raise ConfigError("sensors.mesh", mv, "no mesh point falls inside the field")
    else:
        cpath = _resolve(base, "sensors.csv", t.get("csv"))
        raw["sensors"]["csv"] = str(cpath.resolve())
        csv_name = str(cpath)
        pos = read_csv_positions("sensors.csv", cpath)  # Mission names a row outside the field
    kw = t.pick(_keys(SensorSpec, but=("positions_m", "mesh", "csv", "registry", "ids")))
    t.done()
    if "keys" in kw:  # read when the planner starts (cropduster.sensors.trust); checked readable now
        kpath = _resolve(base, "sensors.keys", kw["keys"])
        read_text("sensors.keys", kpath, MAX_SIDE_FILE_BYTES, side_file=True)
        raw["sensors"]["keys"] = kw["keys"] = str(kpath.resolve())
    return SensorSpec(pos, mesh=mesh, csv=csv_name, **extra, **kw)


def _vehicles(data: Any) -> tuple[VehicleSpec, dict[str, Any], dict[str, Any]]:
    """[vehicles]: the team (count and initial_m required), its sprayer keys (config/product.py)
    and its weather keys (droplet, max_wind_m_s: cropduster/weather/spec.py)."""
    t = _Table(data if data is not None else {}, "vehicles")
    sprayer = t.pick(SPRAYER_KEYS)
    weather = t.pick(WEATHER_VEHICLE_KEYS)
    kw = t.pick(_keys(VehicleSpec), required=("count", "initial_m"))
    t.done()
    return VehicleSpec(**kw), sprayer, weather


def _control(data: Any) -> ControlSpec:
    """[control]: the law, timing and coverage variant."""
    t = _Table(data if data is not None else {}, "control")
    kw = t.pick(_keys(ControlSpec))
    t.done()
    return ControlSpec(**kw)


def _run(data: Any) -> RunSpec:
    """[run]: duration, outputs, seed, limits and how a flight ends."""
    t = _Table(data if data is not None else {}, "run")
    kw = t.pick(_keys(RunSpec))
    t.done()
    if "outputs" in kw:
        if not isinstance(kw["outputs"], list):
            raise ConfigError("run.outputs", kw["outputs"], "must be a list of names")
        kw["outputs"] = tuple(kw["outputs"])
    return RunSpec(**kw)


def _plan(data: Any) -> PlanSpec:
    """[plan]: how `cropduster plan` writes the missions."""
    t = _Table(data if data is not None else {}, "plan")
    kw = t.pick(_keys(PlanSpec))
    t.done()
    return PlanSpec(**kw)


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
    name = string("name", top.get("name", path.stem if path else "mission"))
    description = string("description", top.get("description", ""))
    product = read_product(top.get("product"))
    operator = read_operator(top.get("operator"))
    buffer_m = product.water_buffer_m if product is not None else 0.0
    fspec = _field(top.get("field", required=True), base, raw, buffer_m)
    model = _model(top.get("model"))
    sources = _sources(top.get("sources"), fspec)
    sensors = _sensors(top.get("sensors", required=True), fspec, base, raw)
    vehicles, sprayer_keys, weather_keys = _vehicles(top.get("vehicles", required=True))
    sprayer = read_sprayer(sprayer_keys)
    vehicles = physical_team(vehicles, product, sprayer, fspec.time_scale_s, raw["vehicles"])
    refill = read_refill(top.get("refill"))
    if refill is not None and refill.refill_s is not None:  # one service time: [refill] sets it
        if "refill_s" in raw["vehicles"]:
            raise ConfigError(
                "vehicles.refill_s", raw["vehicles"]["refill_s"], "given with refill.refill_s: keep one"
            )
        vehicles = dataclasses.replace(vehicles, refill_s=refill.refill_s)
    weather = read_weather(
        top.get("weather"),
        weather_keys,
        release_height_m=vehicles.altitude_m,
        product_max_wind_m_s=product.max_wind_m_s if product is not None else None,
        read_side_file=lambda k, v: _side_text(base, raw, k, v),
    )
    control = _control(top.get("control"))
    run = _run(top.get("run"))
    plan = _plan(top.get("plan"))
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
        raw=deep_freeze(raw),
        plan=plan,
        product=product,
        operator=operator,
        sprayer=sprayer,
        refill=refill,
        weather=weather,
    )


def _side_text(base: Path, raw: dict[str, Any], key: str, value: Any) -> tuple[str, str]:
    """A side file named by `key` (e.g. weather.csv): its resolved path (written back absolute
    into `raw`, as the other side files) and its text."""
    p = _resolve(base, key, value)
    table, name = key.split(".")
    raw[table][name] = str(p.resolve())
    return str(p), read_text(key, p, MAX_SIDE_FILE_BYTES, side_file=True)


def load_mission(path: str | Path, overrides: Iterable[str] = ()) -> Mission:
    """Read a mission TOML file, apply 'key.path=value' overrides, validate -> Mission.

    Raises ConfigError(key_path, value, reason) on any problem (its str() is one line)."""
    p = Path(path)
    text = read_text("mission", p, MAX_MISSION_BYTES)
    return mission_from_dict(_toml(text, str(p)), base=p.parent, path=p, overrides=tuple(overrides))


def loads_mission(text: str, *, base: Path | str = ".", overrides: Iterable[str] = ()) -> Mission:
    """Like load_mission, from TOML text."""
    return mission_from_dict(_toml(text, "<text>"), base=base, overrides=tuple(overrides))


def _toml(text: str, where: str) -> dict[str, Any]:
    """The TOML text parsed; a one-line ConfigError for bad or unusable TOML."""
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError("mission", where, f"not valid TOML: {exc}") from None
    except (ValueError, RecursionError) as exc:  # > 4300-digit integers, arrays nested too deep
        raise ConfigError(
            "mission", where, f"not usable TOML: {type(exc).__name__}: {str(exc)[:100]}"
        ) from None
