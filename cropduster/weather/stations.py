"""Weather stations on the sensor network: each station's latest wind (a ``"kind": "wind"``
reading, cropduster.sensors.readings.WindReading, accepted by the readings' validator) on the
mission clock, and their median while fresh.

A station's reading is fresh for ``sensors.max_age_s`` mission seconds after it was taken (the age
after which a pest reading is stale); an older one is forgotten, so a station that goes quiet
hands the wind back to the vehicles' WIND estimates (cropduster.weather.aim.planner_wind).
"""

from __future__ import annotations

import numpy as np

from cropduster.weather.wind import wind_vector

__all__ = ["StationWinds"]


class StationWinds:
    """The latest wind of each weather station (m/s, local x east / y north) and its mission time."""

    def __init__(self, max_age_s: float) -> None:
        self.max_age_s = float(max_age_s)
        self.latest: dict[int | str, tuple[float, np.ndarray]] = {}
        self.accepted = 0  # wind readings taken in all

    def add(self, sensor: int | str, t_mission_s: float, wind_m_s: float, wind_from_deg: float) -> None:
        """One accepted reading of `sensor`, taken at mission time `t_mission_s`."""
        self.accepted += 1
        last = self.latest.get(sensor)
        if last is None or t_mission_s >= last[0]:
            self.latest[sensor] = (float(t_mission_s), wind_vector(float(wind_m_s), float(wind_from_deg)))

    def fresh(self, t_s: float) -> list[np.ndarray]:
        """The stations' winds taken within `max_age_s` before mission time `t_s`."""
        return [u for t, u in self.latest.values() if t_s - t <= self.max_age_s]

    def median(self, t_s: float) -> np.ndarray | None:
        """The fresh stations' median wind, component by component; None when none is fresh."""
        got = self.fresh(t_s)
        return np.median(np.asarray(got), axis=0) if got else None
