"""The mission model every format writes and reads: a home, MAVLink mission items, fence
polygons and rally points of one drone (one sortie).

Frames: navigation items are MAV_FRAME_GLOBAL_RELATIVE_ALT (3: lat/lon degrees, altitude metres
above home), commands MAV_FRAME_MISSION (2). A NaN param means "unset" (QGC writes it as null)."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from cropduster.errors import CropdusterError
from cropduster.link.codec import mavlink as M

__all__ = [
    "MissionFileError",
    "MissionItem",
    "FencePolygon",
    "DroneMission",
    "NAV_COMMANDS",
    "FIRMWARE",
    "command_name",
]

FRAME_MISSION = M.MAV_FRAME_MISSION
FRAME_RELATIVE = M.MAV_FRAME_GLOBAL_RELATIVE_ALT
FIRMWARE = {"ardupilot": M.MAV_AUTOPILOT_ARDUPILOTMEGA, "px4": M.MAV_AUTOPILOT_PX4}
FENCE_ACTION_RTL = 1  # ArduCopter FENCE_ACTION 1: RTL (or LAND) on a breach
FENCE_MARGIN_M = 2.0  # ArduCopter's default FENCE_MARGIN
# commands whose lat/lon are a place the vehicle goes to (checked against the fence)
NAV_COMMANDS = frozenset(
    {
        M.MAV_CMD_NAV_WAYPOINT,
        M.MAV_CMD_NAV_LOITER_TIME,
        M.MAV_CMD_NAV_LAND,
        M.MAV_CMD_NAV_LOITER_UNLIM,
        M.MAV_CMD_NAV_SPLINE_WAYPOINT,
    }
)


class MissionFileError(CropdusterError, ValueError):
    """A mission file that cannot be read or used: names the file, the item and the value."""

    def __init__(self, path: object, where: str, value: object, reason: str) -> None:
        self.path, self.where, self.value, self.reason = str(path), where, value, reason
        shown = repr(value)
        if len(shown) > 80:  # a whole hostile line would bury the reason
            shown = shown[:77] + "..."
        super().__init__(f"{path}: {where} = {shown}: {reason}")


def command_name(cmd: int) -> str:
    """MAV_CMD_NAV_WAYPOINT -> 'NAV_WAYPOINT' (the number when unknown)."""
    entry = M.enums["MAV_CMD"].get(cmd)
    return entry.name.removeprefix("MAV_CMD_") if entry is not None else str(cmd)


@dataclass(frozen=True)
class MissionItem:
    """One MAVLink mission item: command, frame, params 1-4, lat/lon (degrees), alt (metres)."""

    command: int
    frame: int = FRAME_MISSION
    params: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)
    lat_deg: float = 0.0
    lon_deg: float = 0.0
    alt_m: float = 0.0
    autocontinue: bool = True

    @property
    def is_nav(self) -> bool:
        """Whether the item is a NAV command (a place to fly to)."""
        return self.command in NAV_COMMANDS

    def same(self, other: MissionItem, deg_tol: float = 1e-7, tol: float = 1e-4) -> bool:
        """Equal within deg_tol degrees and tol in params/alt (NaN equals NaN)."""

        def eq(a: float, b: float, t: float) -> bool:
            return (math.isnan(a) and math.isnan(b)) or abs(a - b) <= t * max(1.0, abs(a))

        return (
            self.command == other.command
            and self.frame == other.frame
            and all(eq(a, b, tol) for a, b in zip(self.params, other.params, strict=True))
            and abs(self.lat_deg - other.lat_deg) <= deg_tol
            and abs(self.lon_deg - other.lon_deg) <= deg_tol
            and eq(self.alt_m, other.alt_m, tol)
        )


@dataclass(frozen=True)
class FencePolygon:
    """A fence polygon: vertices [(lat, lon), ...] (not closed), inclusion or exclusion."""

    vertices: tuple[tuple[float, float], ...]
    inclusion: bool = True


@dataclass
class DroneMission:
    """One drone's mission (a sortie): home (lat, lon, AMSL alt), items after home, fence,
    rally points (lat, lon, alt above home), the firmware it is for and where it came from.
    fence_action / fence_margin_m: ArduPilot's FENCE_ACTION and FENCE_MARGIN for its fence
    (`upload` sets them, `start-mission` enables the fence and reads them back); dose_speed_m_s:
    the pump guard's CDG_DOSE_SPD for a dose per metre (`upload` sets it; 0: the PWMs are the
    dose over time, and `upload` sets 0 on a vehicle with a guard)."""

    home: tuple[float, float, float]
    items: list[MissionItem]
    fence: list[FencePolygon] = field(default_factory=list)
    rally: list[tuple[float, float, float]] = field(default_factory=list)
    autopilot: str = "ardupilot"
    cruise_speed_m_s: float = 5.0
    source: str = ""
    fence_action: int = FENCE_ACTION_RTL
    fence_margin_m: float = FENCE_MARGIN_M
    dose_speed_m_s: float = 0.0

    def check_inside_fence(self) -> None:
        """MissionFileError naming the first navigation item outside the fence (outside every
        inclusion polygon or inside an exclusion one); lat/lon compared in a local plane."""
        from shapely.geometry import Point, Polygon

        if not self.fence:
            return
        inc = [Polygon([(lon, lat) for lat, lon in f.vertices]) for f in self.fence if f.inclusion]
        exc = [Polygon([(lon, lat) for lat, lon in f.vertices]) for f in self.fence if not f.inclusion]
        for i, it in enumerate(self.items, start=1):
            if not it.is_nav or (it.lat_deg == 0.0 and it.lon_deg == 0.0):
                continue
            p = Point(it.lon_deg, it.lat_deg)
            inside = (not inc or any(poly.covers(p) for poly in inc)) and not any(
                poly.contains(p) for poly in exc
            )
            if not inside:
                raise MissionFileError(
                    self.source or "mission",
                    f"item {i} ({command_name(it.command)})",
                    (round(it.lat_deg, 7), round(it.lon_deg, 7)),
                    "outside the geofence",
                )


def check_item(path: object, where: str, item: MissionItem) -> MissionItem:
    """An item read from a file must fit MISSION_ITEM_INT: command uint16, frame uint8, no
    infinite value (NaN is allowed: QGC's null, 'unspecified')."""
    if not 0 <= item.command <= 0xFFFF:
        raise MissionFileError(path, f"{where} command", item.command, "must be in 0..65535")
    if not 0 <= item.frame <= 0xFF:
        raise MissionFileError(path, f"{where} frame", item.frame, "must be in 0..255")
    values = (*item.params, item.lat_deg, item.lon_deg, item.alt_m)
    if any(math.isinf(v) for v in values):
        raise MissionFileError(path, f"{where} params", values, "must be finite or NaN")
    return item
