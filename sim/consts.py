"""Constants and small helpers shared by the vehicle's parts: flight modes, ACK results,
command-parameter coercion (a leaf module: it imports no other part of sim/)."""

from __future__ import annotations

import math
from typing import Any, TypeAlias

from cropduster.link.codec import mavlink

M = mavlink
# A decoded MAVLink message: pymavlink's classes are untyped, so handlers read fields by name.
MavMessage: TypeAlias = Any
Params: TypeAlias = tuple[float, ...]  # a command's param1..param7 (x, y in degrees for COMMAND_INT)
ACCEPTED, TEMP_REJECTED, DENIED, UNSUPPORTED, FAILED = (
    M.MAV_RESULT_ACCEPTED,
    M.MAV_RESULT_TEMPORARILY_REJECTED,
    M.MAV_RESULT_DENIED,
    M.MAV_RESULT_UNSUPPORTED,
    M.MAV_RESULT_FAILED,
)

# ArduCopter custom modes (also the behaviours PX4's modes are flown with)
Mode = int
STABILIZE, ALT_HOLD, AUTO, GUIDED, LOITER, RTL, LAND, BRAKE = 0, 2, 3, 4, 5, 6, 9, 17
MODE_NAMES = {
    STABILIZE: "STABILIZE",
    ALT_HOLD: "ALT_HOLD",
    AUTO: "AUTO",
    GUIDED: "GUIDED",
    LOITER: "LOITER",
    RTL: "RTL",
    LAND: "LAND",
    BRAKE: "BRAKE",
}
NEEDS_POSITION = {AUTO, LOITER, RTL, BRAKE}
ARMABLE = {STABILIZE, ALT_HOLD, GUIDED, LOITER}


def clamp(v: float, lo: float, hi: float) -> float:
    return lo if v < lo else hi if v > hi else v


def as_int(x: float) -> int:
    """A command parameter as an integer (NaN, which MAVSDK sends for unused ones, is 0)."""
    return int(round(x)) if math.isfinite(x) else 0
