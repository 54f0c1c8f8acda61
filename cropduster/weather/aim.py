"""Aim: the planner's wind, and the spray positions moved by the drift it predicts.

The planner's wind is the measured wind (Observations.wind_m_s, `planner_wind`: the median of
the weather stations' fresh readings, else the median of the vehicles' WIND messages) when there
is one, else the mission's weather (a forecast; in `simulate` the truth's own wind). The coverage
and the spray law work where the deposit lands (each drone's position plus the predicted drift);
the goals they return are moved upwind by the same drift, so the drone releases where the
deposit reaches the goal (cropduster.weather.drift). With `weather.compensate = false` the
planner ignores the drift (it still reads the wind).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from cropduster.weather.spec import WeatherSpec

__all__ = ["WindAim", "peak_wind", "planner_wind", "team_wind"]


def team_wind(estimates: Sequence[tuple[float, float] | None]) -> np.ndarray | None:
    """The team's wind (m/s, x east / y north): the median, component by component, of the
    vehicles' WIND estimates (one wrong estimate cannot move it far); None when none reported."""
    got = [e for e in estimates if e is not None]
    return np.median(np.asarray(got, dtype=float), axis=0) if got else None


def planner_wind(team: np.ndarray | None, stations: np.ndarray | None) -> np.ndarray | None:
    """The measured wind the planner flies by: the stations' median when a station's reading is
    fresh (an anemometer measures the wind; a copter only estimates it, and ArduCopter reports
    0 m/s without drag fusion: docs/autopilot-notes.md "Wind estimate (WIND)"), else the team's."""
    return stations if stations is not None else team


def peak_wind(team: np.ndarray | None, stations: np.ndarray | None) -> float | None:
    """The stronger of the team's and the stations' measured wind speeds (m/s): the wind limit
    holds if either source is above it (safety first); None when neither measured one."""
    speeds = [float(math.hypot(*w)) for w in (team, stations) if w is not None]
    speeds = [v for v in speeds if math.isfinite(v)]
    return max(speeds) if speeds else None


class WindAim:
    """The wind the planner flies by (m/s, local x east / y north) and the drift it predicts."""

    def __init__(self, weather: WeatherSpec) -> None:
        self.weather = weather
        self.model = weather.drift
        self.compensate = bool(weather.compensate)
        self.wind_m_s = np.zeros(2)
        self.measured = False

    def update(self, t_s: float, measured_m_s: np.ndarray | None) -> np.ndarray:
        """Take this tick's wind: the measured vector, or the mission's weather at `t_s`."""
        self.measured = measured_m_s is not None
        u = np.asarray(measured_m_s, dtype=float).reshape(2) if self.measured else self.weather.vector(t_s)
        self.wind_m_s = u if np.all(np.isfinite(u)) else np.zeros(2)
        return self.wind_m_s

    @property
    def speed_m_s(self) -> float:
        return float(math.hypot(*self.wind_m_s))

    @property
    def from_deg(self) -> float:
        """Where the planner's wind blows from (degrees clockwise from north)."""
        u, v = self.wind_m_s
        return math.degrees(math.atan2(-u, -v)) % 360.0 if self.speed_m_s > 0 else 0.0

    @property
    def offset_m(self) -> np.ndarray:
        """The predicted drift of a release (m); zero when not compensating."""
        return self.model.offset_m(self.wind_m_s) if self.compensate else np.zeros(2)

    def landing(self, positions_m: np.ndarray) -> np.ndarray:
        """Where releases at `positions_m` (k, 2) land, by the planner's prediction."""
        return np.asarray(positions_m, dtype=float).reshape(-1, 2) + self.offset_m

    def release(self, wanted_m: np.ndarray) -> np.ndarray:
        """Where to release so that the deposits land at `wanted_m` (k, 2): upwind of them."""
        return np.asarray(wanted_m, dtype=float).reshape(-1, 2) - self.offset_m

    def summary(self) -> dict[str, float | bool]:
        """The planner's wind as decisions.jsonl carries it."""
        off = self.offset_m
        return {
            "wind_m_s": round(self.speed_m_s, 3),
            "wind_from_deg": round(self.from_deg, 1),
            "measured": self.measured,
            "drift_m": round(float(math.hypot(*off)), 3),
        }
