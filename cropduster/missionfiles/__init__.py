"""Pre-planned spray missions as files: planning (planning), the mission model (items), the
formats (.plan: qgc_plan, QGC WPL 110: wpl, GeoJSON and KML: gis), reading any of them back
(reader.read_mission_file) and the MAVLink mission protocol client for upload and AUTO start (upload).

Units: lat/lon in WGS84 degrees, altitudes in metres relative to home, speeds in m/s, times in
seconds; pesticide in the mission's model amount units (see cropduster.config)."""

from cropduster.missionfiles.items import DroneMission, FencePolygon, MissionItem
from cropduster.missionfiles.reader import read_mission_file

__all__ = ["DroneMission", "FencePolygon", "MissionItem", "read_mission_file"]
