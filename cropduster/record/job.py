"""What the record needs from a mission, with defaults for keys a mission may not have: the
product, the applicator, the tank, the pump's calibration, the swath and the field.

``[product]``, ``[operator]``, ``vehicles.tank_l``, ``vehicles.flow_calibration`` and
``vehicles.swath_m`` are read from the Mission where it has them (an attribute, or a key of a
table; the sprayer keys from ``Mission.sprayer``, cropduster/config/product.py), so the record
works with missions that have none of them and with missions that do.
"""

from __future__ import annotations

import hashlib
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

from shapely.geometry import Polygon

from cropduster import __version__
from cropduster.geo import GeoOrigin
from cropduster.record.calibration import FlowCalibration

__all__ = ["ProductInfo", "OperatorInfo", "FlowModel", "Job", "job_from_mission"]


def _get(obj: object, name: str, default: Any = None) -> Any:
    """obj.name, or obj[name] for a table, or `default`."""
    if obj is None:
        return default
    if isinstance(obj, Mapping):
        return obj.get(name, default)
    return getattr(obj, name, default)


@dataclass(frozen=True)
class ProductInfo:
    """The product on the label: name, registration (EPA number or EU authorisation), label rate."""

    name: str = "not given"
    registration: str = "not given"
    rate_l_ha: float | None = None

    @classmethod
    def of(cls, table: object) -> ProductInfo:
        """From a mission's table (attributes or keys); the defaults for None."""
        if table is None:
            return cls()
        rate = _get(table, "rate_l_ha")
        return cls(
            str(_get(table, "name", cls.name)),
            str(_get(table, "registration", cls.registration)),
            None if rate is None else float(rate),
        )


@dataclass(frozen=True)
class OperatorInfo:
    """The applicator and their certificate (optional in a mission)."""

    name: str = "not given"
    certificate: str = "not given"

    @classmethod
    def of(cls, table: object) -> OperatorInfo:
        """From a mission's table (attributes or keys); the defaults for None."""
        if table is None:
            return cls()
        return cls(str(_get(table, "name", cls.name)), str(_get(table, "certificate", cls.certificate)))


@dataclass(frozen=True)
class FlowModel:
    """Pump output PWM -> flow. With a calibration, litres per second. Without one, the PWM's
    fraction of [pwm_off, pwm_full] times ``spray_max_rate`` (model amount per model time unit)
    over ``time_scale_s``: model amount per second, and every "litre" of the record is then a
    model amount (``unit`` says which)."""

    calibration: FlowCalibration | None = None
    pwm_off: float = 1000.0
    pwm_full: float = 2000.0
    spray_max_rate: float = 1.0
    time_scale_s: float = 1.0

    @property
    def unit(self) -> str:
        """What the record's litres are: "L", or "model amount" without a calibration."""
        return "L" if self.calibration is not None else "model amount"

    @property
    def source(self) -> str:
        """One line saying where the flow comes from."""
        if self.calibration is not None:
            return "vehicles.flow_calibration (measured PWM -> L/min pairs)"
        return (
            f"model units: (PWM - {self.pwm_off:g}) / ({self.pwm_full:g} - {self.pwm_off:g}) x "
            f"vehicles.spray_max_rate ({self.spray_max_rate:g} per model time unit of "
            f"{self.time_scale_s:g} s); no vehicles.flow_calibration"
        )

    def per_second(self, pwm_us: Any) -> Any:
        """PWM (us, array) -> flow per second (litres, or model amount without a calibration)."""
        import numpy as np

        pwm = np.asarray(pwm_us, dtype=float)
        if self.calibration is not None:
            return self.calibration.flow_l_min(pwm) / 60.0
        frac = np.clip((pwm - self.pwm_off) / (self.pwm_full - self.pwm_off), 0.0, 1.0)
        return frac * self.spray_max_rate / self.time_scale_s


@dataclass(frozen=True, eq=False)
class Job:
    """One application job: the field (local metres), its no-spray zones, the frame's origin, the
    spraying drones' swath and pump output, the flow model, the product and the applicator."""

    field_name: str
    field_polygon: Polygon
    origin: GeoOrigin
    flow: FlowModel
    swath_m: float
    pump_servo: int = 9
    no_spray: tuple[Polygon, ...] = ()
    product: ProductInfo = field(default_factory=ProductInfo)
    operator: OperatorInfo = field(default_factory=OperatorInfo)
    tank_l: float | None = None
    pattern: str = "boom"  # the deposit: "boom" (swath_m across the track) or "disc" (swath_m wide)
    refill_s: float = 120.0  # on the ground this long, a tank is full again (vehicles.refill_s)
    mission_name: str = ""
    mission_sha256: str = ""
    planner_version: str = __version__

    @property
    def field_area_ha(self) -> float:
        """The field's area in hectares."""
        return float(self.field_polygon.area) / 1e4


def _calibration(vehicles: object) -> FlowCalibration | None:
    """The mission's flow calibration (checked), or None without one."""
    cal = _get(vehicles, "flow_calibration")
    if cal is None or isinstance(cal, FlowCalibration):
        return cal
    return FlowCalibration.from_pairs(cal)


def mission_hash(mission: object) -> str:
    """sha256 of the mission file's bytes (of its TOML text when it has no file)."""
    path = _get(mission, "path")
    if path is not None:
        try:
            with open(path, "rb") as fh:
                return hashlib.sha256(fh.read()).hexdigest()
        except OSError:
            pass
    to_toml = getattr(mission, "to_toml", None)
    return hashlib.sha256(to_toml().encode() if to_toml else b"").hexdigest()


def job_from_mission(mission: Any, origin: GeoOrigin | None = None) -> Job:
    """The Job of a cropduster Mission; `origin` for a mission whose field has none (local only).

    Swath: ``vehicles.swath_m`` where the mission has it, else 2 x ``vehicles.footprint_radius_m``.
    """
    from cropduster.errors import ConfigError

    f, v = mission.field, mission.vehicles
    sprayer = _get(mission, "sprayer") or v  # config/product.py's SprayerSpec: the sprayer keys
    origin = f.origin or origin
    if origin is None:
        raise ConfigError("field.origin", None, "is required for an as-applied record (WGS84 files)")
    swath = _get(sprayer, "swath_m") or 2.0 * float(v.footprint_radius_m)
    plan = _get(mission, "plan")
    flow = FlowModel(
        _calibration(sprayer),
        float(_get(plan, "pwm_off", 1000)),
        float(_get(plan, "pwm_full", 2000)),
        float(v.spray_max_rate),
        float(f.time_scale_s),
    )
    tank = _get(sprayer, "tank_l")
    return Job(
        field_name=str(_get(f, "name") or mission.name),
        field_polygon=f.polygon,
        origin=origin,
        flow=flow,
        swath_m=float(swath),
        pump_servo=int(_get(v, "pump_servo", 9)),
        no_spray=tuple(f.no_spray),
        product=ProductInfo.of(_get(mission, "product")),
        operator=OperatorInfo.of(_get(mission, "operator")),
        tank_l=None if tank is None else float(tank),
        pattern=str(_get(sprayer, "spray_pattern", "boom")),
        refill_s=float(_get(v, "refill_s", 120.0)),
        mission_name=str(mission.name),
        mission_sha256=mission_hash(mission),
    )
