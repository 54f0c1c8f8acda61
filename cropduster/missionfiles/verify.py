"""Upload verification: a sent MISSION_ITEM_INT against the one the vehicle gives back, compared
as the vehicle keeps items (docs/autopilot-notes.md#what-arducopter-keeps-of-a-mission-item).

ArduCopter 4.7 (measured) stores a command without a location (DO items, RTL) with frame 0, an
unused (NaN) param as 0, params and altitude as float32, positions as degE7 integers. What is
left after that normalisation is a real difference, reported with its item and field."""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass
from typing import Any

from cropduster.link.codec import mavlink as M
from cropduster.missionfiles.items import command_name

__all__ = ["LOCATED_COMMANDS", "Difference", "kept", "difference", "same_wire"]

# commands whose x/y/z are a place: ArduPilot keeps their frame (AP_Mission stores a Location)
LOCATED_COMMANDS = frozenset(
    {
        M.MAV_CMD_NAV_WAYPOINT,
        M.MAV_CMD_NAV_LOITER_UNLIM,
        M.MAV_CMD_NAV_LOITER_TURNS,
        M.MAV_CMD_NAV_LOITER_TIME,
        M.MAV_CMD_NAV_LAND,
        M.MAV_CMD_NAV_TAKEOFF,
        M.MAV_CMD_NAV_LOITER_TO_ALT,
        M.MAV_CMD_NAV_SPLINE_WAYPOINT,
        M.MAV_CMD_NAV_PAYLOAD_PLACE,
        M.MAV_CMD_DO_SET_HOME,
        M.MAV_CMD_DO_LAND_START,
        M.MAV_CMD_DO_SET_ROI,
        M.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION,
        M.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_EXCLUSION,
        M.MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION,
        M.MAV_CMD_NAV_FENCE_CIRCLE_EXCLUSION,
        M.MAV_CMD_NAV_RALLY_POINT,
    }
)
PARAMS = ("param1", "param2", "param3", "param4")


def _f32(v: float) -> float:
    """``v`` rounded to float32, as MAVLink carries and ArduPilot stores params."""
    return float(struct.unpack("<f", struct.pack("<f", v))[0])


@dataclass(frozen=True)
class Difference:
    """The first field where a downloaded item is not what was sent (values as kept)."""

    seq: int
    command: int
    field: str
    sent: float
    got: float

    def __str__(self) -> str:
        return (
            f"item {self.seq} ({command_name(self.command)}) {self.field}: sent {self.sent:g}, "
            f"got {self.got:g}"
        )


def kept(msg: Any, ardupilot: bool = True) -> dict[str, float]:
    """The fields of a MISSION_ITEM_INT as the vehicle keeps them: on ArduPilot frame 0 for a
    command without a location and NaN params as 0; params and z as float32 everywhere (NaN
    stays NaN off ArduPilot)."""
    cmd = int(msg.command)
    frame = int(msg.frame)
    if ardupilot and cmd not in LOCATED_COMMANDS:
        frame = 0
    out: dict[str, float] = {"command": cmd, "frame": frame}
    for f in PARAMS:
        v = float(getattr(msg, f))
        out[f] = 0.0 if (ardupilot and math.isnan(v)) else _f32(v)
    out["x"], out["y"], out["z"] = int(msg.x), int(msg.y), _f32(float(msg.z))
    return out


def difference(sent: Any, got: Any, ardupilot: bool = True, autocontinue: bool = True) -> Difference | None:
    """The first field that differs once both items are normalised by `kept`, or None.
    ``autocontinue``: compare it too (ArduPilot returns 0 for fence and rally items)."""
    a, b = kept(sent, ardupilot), kept(got, ardupilot)
    if autocontinue:
        a["autocontinue"], b["autocontinue"] = int(sent.autocontinue), int(got.autocontinue)
    for f, va in a.items():
        vb = b[f]
        if va == vb or (isinstance(va, float) and math.isnan(va) and math.isnan(vb)):
            continue
        return Difference(int(sent.seq), int(sent.command), f, va, vb)
    return None


def same_wire(a: Any, b: Any, ardupilot: bool = True) -> bool:
    """Two MISSION_ITEM_INTs equal as the vehicle keeps them (see `kept`)."""
    return difference(a, b, ardupilot, autocontinue=False) is None
