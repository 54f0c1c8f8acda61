"""Mission files (TOML) -> frozen, validated dataclasses.

Units. Everything in a mission is SI (metres in the field's local frame, x east / y north; seconds)
EXCEPT the `[model]` table and pest amounts, which are in the paper's model units: one model length
unit is `field.scale_m` metres, one model time unit is `field.time_scale_s` seconds. So `model.dt`,
`model.diffusivity`, a source's `rate` (amount per model time unit, with `t` = model time) and
`vehicles.spray_max_rate` / `vehicles.payload` (pest amount = density x model area) keep the
paper's numbers whatever the field size. Model coordinates: (xy_m - bbox_min) / scale_m, so the
field's bounding box becomes [0, W] x [0, H] with the grid's origin at its south-west corner.

Errors. Anything wrong raises ConfigError(key_path, value, reason), e.g.
"model.alpha = 1.5: must be in (0, 1] (the Caputo order)"; unknown keys are rejected by name, a
renamed key by its new name. Primitive checks are cropduster.validate's; a parameter another
layer owns is checked by that layer's rule with the mission's key path (the field's
check_parameters for [model], guidance.check_gains for the dynamics in [vehicles]).

Modules, one job each: checks (point lists, polygons, where a value was written), specs (the
dataclasses and their validation; team: those of [vehicles] and [control]), limits (what a
mission may ask of the machine: coordinates, scales, steps, memory; on plain values, so it needs
no spec), rates (source rate forms), readers (GeoJSON, CSV, sensor mesh), overrides
(key.path=value), tomlwrite (dumps_toml), frozen (read-only trees), loader (TOML tree -> Mission),
expr (the safe expressions of source rates).
"""

from cropduster.config.frozen import FrozenMapping
from cropduster.config.loader import load_mission, loads_mission, mission_from_dict
from cropduster.config.overrides import apply_overrides, parse_override
from cropduster.config.rates import RATE_FORMS, NamedRate
from cropduster.config.readers import sensor_mesh
from cropduster.config.specs import (
    BOUNDARY_KINDS,
    BOUNDARY_PARAMETERS,
    OUTPUT_NAMES,
    BoundarySpec,
    FieldSpec,
    Mission,
    ModelSpec,
    PlanSpec,
    RunSpec,
    SensorSpec,
    SourceSpec,
)
from cropduster.config.team import (
    COVERAGE_KINDS,
    MOTION_KINDS,
    RADIUS_RULES,
    ControlSpec,
    VehicleSpec,
)
from cropduster.config.tomlwrite import dumps_toml
from cropduster.errors import ConfigError

__all__ = [
    "BOUNDARY_KINDS",
    "BOUNDARY_PARAMETERS",
    "COVERAGE_KINDS",
    "MOTION_KINDS",
    "OUTPUT_NAMES",
    "RADIUS_RULES",
    "RATE_FORMS",
    "BoundarySpec",
    "ConfigError",
    "ControlSpec",
    "FieldSpec",
    "FrozenMapping",
    "Mission",
    "ModelSpec",
    "PlanSpec",
    "NamedRate",
    "RunSpec",
    "SensorSpec",
    "SourceSpec",
    "VehicleSpec",
    "apply_overrides",
    "dumps_toml",
    "load_mission",
    "loads_mission",
    "mission_from_dict",
    "parse_override",
    "sensor_mesh",
]
