"""The emulator's wind: SITL's SIM_WIND_SPD / SIM_WIND_DIR (the speed, and where it blows from,
degrees clockwise from north) with the emulator's own SIM_WIND_N / SIM_WIND_E (the air's velocity
north and east) added, reported as ArduCopter reports its estimate: WIND (168), the direction it
blows from and the speed (docs/autopilot-notes.md "Unsolicited messages and parameters" for the
streams). The mission's weather sets SIM_WIND_SPD / SIM_WIND_DIR on every vehicle at start.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from typing import TYPE_CHECKING

from cropduster.weather.spec import WeatherSpec
from cropduster_sim.consts import M

if TYPE_CHECKING:
    from cropduster_sim.params import ParamTable
    from cropduster_sim.view import VehicleView

__all__ = ["air_velocity_ne", "set_mission_wind", "wind"]


def air_velocity_ne(params: ParamTable) -> tuple[float, float]:
    """The air's velocity (m/s north, east) the vehicle's parameters set."""

    def get(name: str, default: float) -> float:
        """The value as the vehicle uses it (ParamTable.used, constrained), else as stored."""
        return float(params.used.get(name, params[name])) if name in params else default

    spd, frm = get("SIM_WIND_SPD", 0.0), math.radians(get("SIM_WIND_DIR", 0.0))
    return get("SIM_WIND_N", 0.0) - spd * math.cos(frm), get("SIM_WIND_E", 0.0) - spd * math.sin(frm)


def wind(v: VehicleView) -> object:
    """WIND (168): direction the wind blows from (deg, 0..360), speed (m/s), vertical speed 0."""
    n, e = air_velocity_ne(v.params)
    speed = math.hypot(n, e)
    frm = math.degrees(math.atan2(-e, -n)) % 360.0 if speed > 0 else 0.0
    return M.MAVLink_wind_message(frm, speed, 0.0)


def set_mission_wind(tables: Iterable[ParamTable], weather: WeatherSpec) -> None:
    """SIM_WIND_SPD / SIM_WIND_DIR of each vehicle from the mission's wind at mission time 0."""
    speed, frm = weather.wind.at(0.0)
    for p in tables:
        if "SIM_WIND_SPD" in p:
            p.set("SIM_WIND_SPD", speed)
            p.set("SIM_WIND_DIR", frm)
