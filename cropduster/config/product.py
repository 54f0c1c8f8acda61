"""The job's physical tables: ``[product]`` (the label), ``[operator]`` (the applicator) and the
sprayer keys of ``[vehicles]`` (``tank_l``, ``flow_calibration``, ``swath_m``), and the one
conversion between the model's pest amounts and litres of tank mix (``product.kill_per_l``).

With ``[product]`` the team's model-unit figures follow from the litres (docs/reference.md,
"Physical units"): ``vehicles.payload`` = tank_l x kill_per_l (model amount), and
``vehicles.spray_max_rate`` = the calibration's highest flow (L/min) / 60 x field.time_scale_s x
kill_per_l (model amount per model time unit), so the spray law's rate is a flow in L/min and the
pump's PWM is the calibration's inverse of it. A mission without ``[product]`` is unchanged.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from cropduster.config.checks import shorten
from cropduster.errors import ConfigError
from cropduster.record.calibration import FlowCalibration
from cropduster.validate import choice, nonneg, positive, string

__all__ = [
    "ProductSpec",
    "OperatorSpec",
    "SprayerSpec",
    "SPRAYER_KEYS",
    "read_product",
    "read_operator",
    "read_sprayer",
    "physical_team",
    "label_dose_model",
    "model_units_tree",
]

SPRAYER_KEYS = ("tank_l", "flow_calibration", "swath_m", "spray_pattern")  # [vehicles] keys read here
SPRAY_PATTERNS = ("boom", "disc")  # vehicles.spray_pattern: the deposit across the track, or a disc
M2_PER_HA = 1e4


def _table(data: Any, key: str, known: tuple[str, ...], required: tuple[str, ...] = ()) -> dict[str, Any]:
    """A TOML table's keys, refusing one that is not `known` and naming a missing `required` one."""
    if not isinstance(data, Mapping):
        raise ConfigError(key, shorten(data), "must be a table")
    for k in data:
        if k not in known:
            raise ConfigError(f"{key}.{k}", shorten(data[k]), f"unknown key (known here: {', '.join(known)})")
    for k in required:
        if k not in data:
            raise ConfigError(f"{key}.{k}", None, "is required")
    return dict(data)


def _optional(key: str, value: float | None, check: Any) -> float | None:
    """`check(key, value)` as a float, or None for None."""
    return None if value is None else float(check(key, value))


@dataclass(frozen=True)
class ProductSpec:
    """The product's label: name, registration (EPA number or EU authorisation), the maximum
    rate (L/ha, optional minimum), maximum wind (m/s), buffer to water (m), re-entry interval (h),
    and ``kill_per_l``, the model pest amount one litre of tank mix removes."""

    name: str
    registration: str
    rate_l_ha: float
    kill_per_l: float
    min_rate_l_ha: float | None = None
    max_wind_m_s: float | None = None
    water_buffer_m: float = 0.0
    reentry_h: float | None = None

    def __post_init__(self) -> None:
        """Check every value as its key in [product]."""
        string("product.name", self.name)
        string("product.registration", self.registration)
        object.__setattr__(self, "rate_l_ha", float(positive("product.rate_l_ha", self.rate_l_ha)))
        object.__setattr__(self, "kill_per_l", float(positive("product.kill_per_l", self.kill_per_l)))
        low = _optional("product.min_rate_l_ha", self.min_rate_l_ha, nonneg)
        if low is not None and low > self.rate_l_ha:
            raise ConfigError(
                "product.min_rate_l_ha", self.min_rate_l_ha, f"above product.rate_l_ha = {self.rate_l_ha:g}"
            )
        object.__setattr__(self, "min_rate_l_ha", low)
        object.__setattr__(
            self, "max_wind_m_s", _optional("product.max_wind_m_s", self.max_wind_m_s, positive)
        )
        object.__setattr__(
            self, "water_buffer_m", float(nonneg("product.water_buffer_m", self.water_buffer_m))
        )
        object.__setattr__(self, "reentry_h", _optional("product.reentry_h", self.reentry_h, nonneg))


@dataclass(frozen=True)
class OperatorSpec:
    """The applicator and their certificate, as the record names them."""

    name: str
    certificate: str = "not given"

    def __post_init__(self) -> None:
        """Both are text."""
        string("operator.name", self.name)
        string("operator.certificate", self.certificate)


@dataclass(frozen=True)
class SprayerSpec:
    """Each drone's sprayer: its tank (L), the pump's measured flow calibration (PWM us -> L/min),
    the swath it lays (m; None: twice vehicles.footprint_radius_m) and how the as-applied map
    lays it: "boom" (swath_m across the track) or "disc" (a disc swath_m wide under the drone,
    the field model's footprint; a drone that sprays hovering, as the closed loop's)."""

    tank_l: float | None = None
    flow_calibration: FlowCalibration | None = None
    swath_m: float | None = None
    spray_pattern: str = "boom"

    def __post_init__(self) -> None:
        """Check the tank, swath and pattern; a calibration given as pairs is checked as one."""
        choice("vehicles.spray_pattern", self.spray_pattern, SPRAY_PATTERNS)
        object.__setattr__(self, "tank_l", _optional("vehicles.tank_l", self.tank_l, positive))
        object.__setattr__(self, "swath_m", _optional("vehicles.swath_m", self.swath_m, positive))
        cal = self.flow_calibration
        if cal is not None and not isinstance(cal, FlowCalibration):
            object.__setattr__(self, "flow_calibration", FlowCalibration.from_pairs(cal))
        cal = self.flow_calibration
        if cal is not None and cal.max_l_min <= 0.0:
            raise ConfigError(
                "vehicles.flow_calibration",
                [list(p) for p in zip(cal.pwm_us, cal.l_min, strict=True)],
                "no flow",
            )

    def flow_l_min(self, rate_model: float, product: ProductSpec, time_scale_s: float) -> float:
        """A spray law's rate (model amount per model time unit) as the flow it is (L/min)."""
        return float(rate_model) / (product.kill_per_l * float(time_scale_s)) * 60.0

    def pwm_for_rate(self, rate_model: float, product: ProductSpec, time_scale_s: float) -> float:
        """The pump PWM (us) for a law's rate: the calibration inverted at its flow."""
        if self.flow_calibration is None:
            raise ConfigError("vehicles.flow_calibration", None, "is required to turn a rate into a PWM")
        return self.flow_calibration.pwm_for(self.flow_l_min(rate_model, product, time_scale_s))


def read_product(data: Any) -> ProductSpec | None:
    """[product] -> ProductSpec, or None when the mission has no such table."""
    if data is None:
        return None
    known = tuple(f.name for f in dataclasses.fields(ProductSpec))
    t = _table(data, "product", known, ("name", "registration", "rate_l_ha", "kill_per_l"))
    return ProductSpec(**t)


def read_operator(data: Any) -> OperatorSpec | None:
    """[operator] -> OperatorSpec, or None when the mission has no such table."""
    if data is None:
        return None
    return OperatorSpec(**_table(data, "operator", ("name", "certificate"), ("name",)))


def read_sprayer(values: Mapping[str, Any]) -> SprayerSpec:
    """The sprayer keys of [vehicles] (those of SPRAYER_KEYS present) -> SprayerSpec."""
    return SprayerSpec(**{k: values[k] for k in SPRAYER_KEYS if k in values})


def physical_team(
    vehicles: Any,
    product: ProductSpec | None,
    sprayer: SprayerSpec,
    time_scale_s: float,
    written: Mapping[str, Any],
) -> Any:
    """The VehicleSpec with its model figures from the litres when there is a [product]
    (payload and spray_max_rate: the module docstring); unchanged without one. `written` is the
    mission's [vehicles] table, so a model figure written beside the litres is refused by name."""
    if product is None:
        return vehicles
    for key in ("tank_l", "flow_calibration"):
        if getattr(sprayer, key) is None:
            raise ConfigError(f"vehicles.{key}", None, "is required with [product] (litres need it)")
    for key in ("payload", "spray_max_rate"):
        if key in written:
            raise ConfigError(
                f"vehicles.{key}",
                shorten(written[key]),
                "follows from vehicles.tank_l, vehicles.flow_calibration and product.kill_per_l "
                "with [product]: remove it",
            )
    assert sprayer.tank_l is not None and sprayer.flow_calibration is not None
    payload = sprayer.tank_l * product.kill_per_l
    max_rate = sprayer.flow_calibration.max_l_min / 60.0 * float(time_scale_s) * product.kill_per_l
    if not (math.isfinite(payload) and math.isfinite(max_rate)):
        raise ConfigError("product.kill_per_l", product.kill_per_l, "gives a non-finite payload or rate")
    return dataclasses.replace(vehicles, payload=payload, spray_max_rate=max_rate)


def model_units_tree(mission: Any) -> dict[str, Any]:
    """The mission's TOML tree as the model-unit mission it flies: without [product] and
    [operator], vehicles.payload and spray_max_rate written out, a GIS field written as
    polygon_m and no_spray_m (local metres, its holes and buffered water among the zones), for
    a rebuild that sets model figures (the lawnmower baseline's raised spray cap)."""
    from cropduster.config.frozen import thaw

    tree: dict[str, Any] = thaw(mission.raw)
    if mission.product is None:
        return tree
    tree.pop("product", None)
    tree.pop("operator", None)
    vehicles = tree.setdefault("vehicles", {})
    for key in SPRAYER_KEYS:
        vehicles.pop(key, None)
    vehicles.update(
        payload=float(mission.vehicles.payload), spray_max_rate=float(mission.vehicles.spray_max_rate)
    )
    f = tree.setdefault("field", {})
    if "file" in f:
        for key in ("file", "name", "exclusions_from", "water_from"):
            f.pop(key, None)
        f["polygon_m"] = [list(map(float, c)) for c in mission.field.polygon.exterior.coords]
        f["no_spray_m"] = [[list(map(float, c)) for c in z.exterior.coords] for z in mission.field.no_spray]
    return tree


def label_dose_model(product: ProductSpec | None, scale_m: float) -> float | None:
    """The label's rate as a dose in model units (model amount per model area: L/ha x
    kill_per_l / 10^4 m^2 x scale_m^2), or None without a [product]."""
    if product is None:
        return None
    return product.rate_l_ha * product.kill_per_l / M2_PER_HA * float(scale_m) ** 2
