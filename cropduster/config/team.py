"""The drone team's tables: [vehicles] (the drones, their dynamics, limits, safety margins and
link-loss set-up) and [control] (the spray law, goal timing and the coverage variant), each a
frozen dataclass validating itself in __post_init__, as the other specs (config.specs)."""

from __future__ import annotations

import math
import re
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from cropduster.choices import LinkLossAction, PumpMethod, values
from cropduster.config.checks import check_points, shorten
from cropduster.config.frozen import FrozenMapping
from cropduster.errors import ConfigError
from cropduster.validate import choice, in_range, integer, nonneg, positive, real, string

__all__ = [
    "VehicleSpec",
    "ControlSpec",
    "LINK_LOSS_ACTIONS",
    "PUMP_METHODS",
    "COVERAGE_KINDS",
    "MOTION_KINDS",
    "RADIUS_RULES",
    "ESTIMATOR_KINDS",
]

LINK_LOSS_ACTIONS = values(LinkLossAction)  # vehicles.link_loss_action
# vehicles.pump_method, in the order its error message lists them
PUMP_METHODS = (PumpMethod.SPRAYER.value, PumpMethod.SERVO.value)
COVERAGE_KINDS = ("centralized", "distributed")
MOTION_KINDS = ("cvt", "path")
RADIUS_RULES = ("exact", "paper")
ESTIMATOR_KINDS = ("model", "readings")
_LAW_RE = re.compile(r"^[A-Za-z_][A-Za-z0-9_\-]*$")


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
    # sent to refill at this fraction of the tank (cropduster.refills, docs/design.md#refills);
    # 0: only when it is empty (without [refill]: the dry-tank RTL home)
    refill_below: float = 0.15
    pump_servo: int = 9  # the autopilot output (SERVOn) that drives the pump
    # the onboard link-loss measure (ArduPilot, set when a vehicle is prepared): the GCS failsafe
    # (FS_GCS_ENABLE: land 5, brake 7, rtl 1; off leaves it alone) after gcs_failsafe_timeout_s
    # without the planner's heartbeat; pump_method "servo" (DO_SET_SERVO: sprays at any speed,
    # but the output holds its PWM through every failsafe and disarm: a two-way cut sprays on)
    # or "sprayer" (AC_Sprayer: stops by itself below SPRAY_SPEED_MIN, so a copter braking in
    # a failsafe stops spraying; it never sprays in a hover). docs/autopilot-notes.md
    # "GCS failsafe" and "Pump through failsafes".
    link_loss_action: LinkLossAction = LinkLossAction.LAND
    gcs_failsafe_timeout_s: float = 5.0
    pump_method: PumpMethod = PumpMethod.SERVO
    # the pump runs only above this height over home (cropduster.service.watchdog), and a
    # vehicle (or its home) farther than max_start_distance_m from the field is not flown
    min_spray_alt_m: float = 1.0
    max_start_distance_m: float = 300.0

    def __post_init__(self) -> None:
        from cropduster.guidance.dynamics import check_gains  # heavy: import on use

        integer("vehicles.count", self.count, 1, 256)
        init = check_points("vehicles.initial_m", self.initial_m)
        if len(init) != self.count:
            raise ConfigError(
                "vehicles.initial_m",
                shorten(init.tolist()),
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
            raise ConfigError(
                "vehicles.link_timeout_s",
                self.link_timeout_s,
                "must be in (0, 1.5] (a lost drone leaves the CVT within 2 s)",
            )
        nonneg("vehicles.refill_s", self.refill_s)
        below = in_range("vehicles.refill_below", self.refill_below, 0, 1, lo_open=False, hi_open=True)
        object.__setattr__(self, "refill_below", below)
        integer("vehicles.pump_servo", self.pump_servo, 1, 16)
        action = choice("vehicles.link_loss_action", self.link_loss_action, LINK_LOSS_ACTIONS)
        object.__setattr__(self, "link_loss_action", LinkLossAction(action))
        if not 2.0 <= real("vehicles.gcs_failsafe_timeout_s", self.gcs_failsafe_timeout_s) <= 120.0:
            raise ConfigError(
                "vehicles.gcs_failsafe_timeout_s",
                self.gcs_failsafe_timeout_s,
                "must be in [2, 120] s (ArduCopter's FS_GCS_TIMEOUT range)",
            )
        method = choice("vehicles.pump_method", self.pump_method, PUMP_METHODS)
        object.__setattr__(self, "pump_method", PumpMethod(method))
        nonneg("vehicles.min_spray_alt_m", self.min_spray_alt_m)
        positive("vehicles.max_start_distance_m", self.max_start_distance_m)
        if self.paths_m is not None:
            object.__setattr__(self, "paths_m", self._paths())

    def _paths(self) -> tuple[np.ndarray, ...]:
        """vehicles.paths_m: one list of [x, y] waypoints (metres) per vehicle, in vehicle order."""
        paths = self.paths_m
        if not isinstance(paths, list | tuple):
            raise ConfigError(
                "vehicles.paths_m", shorten(paths), "must be a list of waypoint lists, one per vehicle"
            )
        out = tuple(check_points(f"vehicles.paths_m[{i}]", p) for i, p in enumerate(paths))
        if len(out) != self.count:
            raise ConfigError(
                "vehicles.paths_m",
                shorten([p.tolist() for p in out]),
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
