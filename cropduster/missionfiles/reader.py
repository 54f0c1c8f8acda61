"""Reading a mission file back, whatever its format: ``read_mission_file`` tells a QGroundControl
.plan (JSON) from a QGC WPL 110 file by its first bytes and hands it to that format's reader."""

from __future__ import annotations

from pathlib import Path

from cropduster.config.readers import MAX_SIDE_FILE_BYTES, read_text
from cropduster.errors import ConfigError
from cropduster.missionfiles import qgc_plan, wpl
from cropduster.missionfiles.items import DroneMission, MissionFileError


def read_mission_file(path: str | Path) -> DroneMission:
    """A .plan (QGroundControl JSON) or .waypoints/.txt (QGC WPL 110) file -> DroneMission."""
    p = Path(path)
    try:  # a regular UTF-8 file under the side-file limit (not /dev/zero, a FIFO, 5 GB)
        head = read_text("file", p, MAX_SIDE_FILE_BYTES)[:64]
    except ConfigError as exc:
        raise MissionFileError(p, "file", str(p), exc.reason) from None
    if head.lstrip().startswith("{"):
        return qgc_plan.read_plan(p)
    if head.startswith("QGC WPL"):
        return wpl.read_wpl(p)
    raise MissionFileError(
        p,
        "file",
        head.splitlines()[0] if head else "",
        "neither a QGroundControl .plan (JSON) nor a QGC WPL 110 file",
    )
