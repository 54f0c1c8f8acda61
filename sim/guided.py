"""GUIDED setpoints decoded as ArduCopter 4.x does: SET_POSITION_TARGET_LOCAL_NED (frames 1/7/8/9)
and SET_POSITION_TARGET_GLOBAL_INT (frames 0/3/5/6/10/11) into a position and/or velocity in the
EKF origin's NED frame, with type_mask all-or-none for position and velocity.

Pure functions: the vehicle applies the result to its Navigator (sim/messages.py ``_setpoint``).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import NamedTuple

from cropduster_sim.consts import M

POS_IGNORE, VEL_IGNORE = 0b111, 0b111000  # POSITION_TARGET_TYPEMASK x/y/z bits
YAW_IGNORE_BIT = 10
Vec3 = tuple[float, float, float]
LOCAL_FRAMES = frozenset(
    {M.MAV_FRAME_LOCAL_NED, M.MAV_FRAME_LOCAL_OFFSET_NED, M.MAV_FRAME_BODY_NED, M.MAV_FRAME_BODY_OFFSET_NED}
)
GLOBAL_FRAMES = frozenset(
    {
        M.MAV_FRAME_GLOBAL_INT,
        M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
        M.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT,
        M.MAV_FRAME_GLOBAL,
        M.MAV_FRAME_GLOBAL_RELATIVE_ALT,
        M.MAV_FRAME_GLOBAL_TERRAIN_ALT,
    }
)
AMSL_FRAMES = frozenset({M.MAV_FRAME_GLOBAL_INT, M.MAV_FRAME_GLOBAL})


class Setpoint(NamedTuple):
    """A decoded setpoint: ``pos`` / ``vel`` are None where the type_mask ignores them; an
    ``invalid`` reason (the stats key) means ArduCopter brakes and holds instead."""

    pos: Vec3 | None = None
    vel: Vec3 | None = None
    yaw: float | None = None  # explicit heading, rad (None: face the travel)
    invalid: str = ""


def _masked(mask: int, pos: Vec3, vel: Vec3, yaw: float) -> Setpoint:
    """Position and velocity each used all-or-none (any one ignore bit drops all three); a
    NaN/inf in a used field or nothing usable (acceleration is not modelled) is invalid."""
    pos_used = not mask & POS_IGNORE
    vel_used = not mask & VEL_IGNORE
    if (pos_used and not all(map(math.isfinite, pos))) or (vel_used and not all(map(math.isfinite, vel))):
        return Setpoint(invalid="setpoint_nan")
    if not (pos_used or vel_used):
        return Setpoint(invalid="setpoint_invalid_mask")
    use_yaw = not (mask >> YAW_IGNORE_BIT) & 1 and math.isfinite(yaw)
    return Setpoint(pos if pos_used else None, vel if vel_used else None, yaw if use_yaw else None)


def decode_local(msg, here: Vec3, heading: float) -> Setpoint:
    """SET_POSITION_TARGET_LOCAL_NED: LOCAL_NED from the origin, the OFFSET frames from
    ``here``, the BODY frames rotated by ``heading``."""
    f = msg.coordinate_frame
    if f not in LOCAL_FRAMES:
        return Setpoint(invalid=f"setpoint_frame:{f}")  # ArduCopter: invalid input -> stop
    x, y, vx, vy = msg.x, msg.y, msg.vx, msg.vy
    if f == M.MAV_FRAME_BODY_NED or f == M.MAV_FRAME_BODY_OFFSET_NED:
        c, s = math.cos(heading), math.sin(heading)
        x, y = c * x - s * y, s * x + c * y
        vx, vy = c * vx - s * vy, s * vx + c * vy
    if f == M.MAV_FRAME_LOCAL_NED:
        pos = (x, y, msg.z)
    else:
        pos = (here[0] + x, here[1] + y, here[2] + msg.z)
    return _masked(msg.type_mask, pos, (vx, vy, msg.vz), msg.yaw)


def decode_global(
    msg, here: Vec3, home_alt_m: float, ned_of: Callable[[float, float, float], Vec3]
) -> Setpoint:
    """SET_POSITION_TARGET_GLOBAL_INT: lat/lon to NED by ``ned_of(lat, lon, alt above home)``;
    the AMSL frames' altitude made relative to home (``home_alt_m``)."""
    f = msg.coordinate_frame
    if f not in GLOBAL_FRAMES:
        return Setpoint(invalid=f"setpoint_frame:{f}")
    alt = msg.alt - home_alt_m if f in AMSL_FRAMES else msg.alt
    pos = here
    if not msg.type_mask & POS_IGNORE:  # any position bit set: the position is unused
        if not (abs(msg.lat_int) <= 900000000 and abs(msg.lon_int) <= 1800000000):
            return Setpoint(invalid="setpoint_latlon")  # ArduCopter's check_latlng -> stop
        pos = ned_of(msg.lat_int / 1e7, msg.lon_int / 1e7, alt)
    return _masked(msg.type_mask, pos, (msg.vx, msg.vy, msg.vz), msg.yaw)
