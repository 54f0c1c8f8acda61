"""`QGC WPL 110` text missions (Mission Planner, MAVProxy, pymavlink's mavwp): writer and reader.

A header line, then one row per item with 12 tab-separated columns INDEX, CURRENT, FRAME,
COMMAND, P1-P4, LAT, LON, ALT, AUTOCONTINUE; row 0 is home (ArduPilot's convention, written for
PX4 too so the file reads the same everywhere). Lat/lon are written with 8 decimals (pymavlink's
own writer keeps 6, ~0.1 m), so a round trip is exact to 1e-8 degrees. The format has no fence
or rally section: those go in the .plan."""

from __future__ import annotations

import math
from pathlib import Path

from cropduster.link.codec import mavlink as M
from cropduster.missionfiles.items import DroneMission, MissionFileError, MissionItem, check_item

__all__ = ["write_wpl", "read_wpl", "HEADER"]

HEADER = "QGC WPL 110"


def _g(v: float) -> str:
    """A number as the WPL text keeps it (repr, or nan)."""
    return "nan" if math.isnan(v) else repr(float(v))


def _row(i: int, it: MissionItem, current: int = 0) -> str:
    """One tab-separated WPL row of 12 columns."""
    cols = [
        str(i),
        str(current),
        str(int(it.frame)),
        str(int(it.command)),
        *(_g(p) for p in it.params),
        f"{it.lat_deg:.8f}",
        f"{it.lon_deg:.8f}",
        _g(it.alt_m),
        "1" if it.autocontinue else "0",
    ]
    return "\t".join(cols)


def write_wpl(m: DroneMission, path: Path) -> Path:
    """Write a QGC WPL 110 file: home as row 0, then the mission items."""
    home = MissionItem(
        M.MAV_CMD_NAV_WAYPOINT, M.MAV_FRAME_GLOBAL, lat_deg=m.home[0], lon_deg=m.home[1], alt_m=m.home[2]
    )
    rows = [HEADER, _row(0, home, current=1)] + [_row(i, it) for i, it in enumerate(m.items, 1)]
    path.write_text("\n".join(rows) + "\n", encoding="utf-8")
    return path


def read_wpl(path: Path) -> DroneMission:
    """A QGC WPL 110 file -> DroneMission (row 0 is home); `#` lines and blank lines skipped."""
    lines = path.read_text(encoding="utf-8").splitlines()
    if not lines or not lines[0].startswith("QGC WPL 110"):
        raise MissionFileError(path, "line 1", lines[0] if lines else "", "must be 'QGC WPL 110'")
    rows: list[MissionItem] = []
    for n, line in enumerate(lines[1:], start=2):
        if not line.strip() or line.lstrip().startswith("#"):
            continue
        cols = line.split("\t")
        if len(cols) != 12:
            raise MissionFileError(
                path, f"line {n}", line, f"has {len(cols)} tab-separated columns, needs 12"
            )
        try:
            idx, cur, frame, cmd = (int(c) for c in cols[:4])
            vals = [float(c) for c in cols[4:11]]
            auto = int(cols[11])
        except ValueError as exc:
            raise MissionFileError(path, f"line {n}", line, f"not numbers ({exc})") from None
        if idx != len(rows):
            raise MissionFileError(path, f"line {n} INDEX", idx, f"expected {len(rows)}")
        if frame != M.MAV_FRAME_MISSION and not (abs(vals[4]) <= 90 and abs(vals[5]) <= 180):
            raise MissionFileError(path, f"line {n} LAT/LON", vals[4:6], "not a latitude/longitude")
        params = (vals[0], vals[1], vals[2], vals[3])
        rows.append(
            check_item(
                path, f"line {n}", MissionItem(cmd, frame, params, vals[4], vals[5], vals[6], bool(auto))
            )
        )
    if not rows:
        raise MissionFileError(path, "line 2", None, "no home row (row 0)")
    home = rows[0]
    return DroneMission(home=(home.lat_deg, home.lon_deg, home.alt_m), items=rows[1:], source=str(path))
