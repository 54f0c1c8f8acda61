"""What goes into the Controller and what comes out of it (cropduster.control), as plain data.

`Observations` are what a planner can know at one tick: new readings, each drone's measured
position and velocity, its payload left, when its last telemetry arrived and whether it is on the
ground. `Commands` are what it decides: goals, setpoints (position + velocity), spray rates and
ordered events (pump off, RTL, land, take off, leave/rejoin the coverage), plus the safety
interventions that shaped them. SI units: metres in the field's local frame (x east, y north),
seconds on the mission clock; spray rates and payloads in model amounts (as the mission gives them).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from enum import StrEnum
from typing import Any

import numpy as np

from cropduster.sensors import Reading, ReadingBatch

__all__ = [
    "EventKind",
    "Event",
    "Intervention",
    "Clamp",
    "GoalUpdate",
    "Observations",
    "Commands",
    "STOP_KINDS",
]


class EventKind(StrEnum):
    """A discrete command to one drone. Order within a tick matters (pump off before RTL)."""

    PUMP_OFF = "pump_off"
    RTL = "rtl"
    LAND = "land"
    FAILSAFE = "failsafe"
    TAKEOFF = "takeoff"
    EXCLUDE = "exclude"  # left the coverage (link lost, tank dry): the others cover its area
    INCLUDE = "include"  # back in the coverage


STOP_KINDS = frozenset({EventKind.RTL, EventKind.LAND, EventKind.FAILSAFE})


@dataclass(frozen=True)
class Event:
    """A command to one drone (pump off, RTL, exclude, ...) with why, in the order it must happen."""

    kind: EventKind
    vehicle: int
    reason: str = ""


@dataclass(frozen=True)
class Intervention:
    """The safety layer changed a command: which rule, which drone, and what it did."""

    rule: str
    vehicle: int
    detail: str = ""


@dataclass(frozen=True)
class Clamp:
    """One goal or setpoint moved back into the allowed region: which vehicle, from where, to
    where (metres)."""

    index: int
    requested: tuple[float, float]
    clamped: tuple[float, float]

    @property
    def distance_m(self) -> float:
        """How far the requested point was moved (metres)."""
        return float(np.hypot(self.requested[0] - self.clamped[0], self.requested[1] - self.clamped[1]))


@dataclass(frozen=True)
class GoalUpdate:
    """A goal recomputation: the goals (after the safety clamps), the clamps, and the sensors
    (or estimate points) each drone read for it (0 for drones outside the coverage)."""

    goals_m: np.ndarray
    clamps: tuple[Clamp, ...]
    sensors_read: np.ndarray


def _array(name: str, value: object, shape: tuple[int, ...], dtype=float, finite: bool = True) -> np.ndarray:
    """A read-only copy of `value` of this shape; NaN (and, if `finite`, inf) refused by name."""
    a = np.array(value, dtype=dtype)
    if a.shape != shape:
        raise ValueError(f"observations.{name}: shape {a.shape}, expected {shape}")
    if dtype is float and (np.any(np.isnan(a)) or finite and not np.all(np.isfinite(a))):
        raise ValueError(f"observations.{name} = {a.tolist()!r}: must be finite")
    a.flags.writeable = False
    return a


@dataclass(frozen=True)
class Observations:
    """One tick's view of the team (n drones). `last_telemetry_s` is the mission-clock time of
    each drone's latest telemetry (the link state); `landed` is True for a drone on the ground."""

    positions_m: np.ndarray
    velocities_m_s: np.ndarray
    payload_left: np.ndarray
    last_telemetry_s: np.ndarray
    readings: Sequence[Reading] | ReadingBatch = ()  # a ReadingBatch from the service
    landed: np.ndarray | None = None
    # the team's measured wind (m/s, x east / y north; cropduster.weather.aim), None: not measured
    wind_m_s: np.ndarray | None = None
    # the strongest measured wind speed of its sources (m/s: the stations', the vehicles'), which
    # the wind limit holds on (cropduster.weather.gate); None: the speed of wind_m_s
    wind_peak_m_s: float | None = None

    def __post_init__(self) -> None:
        p = np.asarray(self.positions_m, dtype=float).reshape(-1, 2)
        n = len(p)
        object.__setattr__(self, "positions_m", _array("positions_m", p, (n, 2)))
        object.__setattr__(self, "velocities_m_s", _array("velocities_m_s", self.velocities_m_s, (n, 2)))
        object.__setattr__(self, "payload_left", _array("payload_left", self.payload_left, (n,)))
        object.__setattr__(
            self,
            "last_telemetry_s",  # -inf: never heard from
            _array("last_telemetry_s", self.last_telemetry_s, (n,), finite=False),
        )
        landed = np.zeros(n, dtype=bool) if self.landed is None else self.landed
        object.__setattr__(self, "landed", _array("landed", landed, (n,), bool))
        if self.wind_m_s is not None:
            object.__setattr__(self, "wind_m_s", _array("wind_m_s", self.wind_m_s, (2,)))

    @property
    def count(self) -> int:
        """How many drones are observed."""
        return len(self.positions_m)


@dataclass(frozen=True)
class Commands:
    """One tick's decisions. `setpoints_m` / `setpoint_velocities_m_s` are where each drone
    should be (the virtual vehicle) one control period after `t_s`, to be sent only where
    `guided` (drones under the autopilot's own RTL/landing are not); `rates` the spray rate from
    `t_s` on; `goal_update` is set when the goals were recomputed this tick; `in_coverage` says
    which drones the coverage used."""

    t_s: float
    goals_m: np.ndarray
    setpoints_m: np.ndarray
    setpoint_velocities_m_s: np.ndarray
    rates: np.ndarray
    events: tuple[Event, ...] = ()
    interventions: tuple[Intervention, ...] = ()
    goal_update: GoalUpdate | None = None
    in_coverage: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=bool))
    guided: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=bool))
    wind: Mapping[str, Any] | None = None  # the wind the planner used (cropduster.weather.aim)

    def events_for(self, vehicle: int) -> list[Event]:
        """The events for one drone, in order."""
        return [e for e in self.events if e.vehicle == vehicle]
