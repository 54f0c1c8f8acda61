"""The mission's weather: the `[weather]` table (a steady wind with gusts and turbulence, or a CSV
series of t_s,wind_m_s,wind_from_deg) and the team's droplet class and wind limit
(`vehicles.droplet`, `vehicles.max_wind_m_s`), read into one frozen WeatherSpec.

The limit that holds is the stricter of `vehicles.max_wind_m_s` and `product.max_wind_m_s`.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from cropduster.errors import ConfigError
from cropduster.validate import boolean, nonneg, positive, real, string
from cropduster.weather.drift import SETTLING_M_S, DriftModel
from cropduster.weather.wind import Wind, WindSeries

__all__ = ["WEATHER_KEYS", "WEATHER_VEHICLE_KEYS", "WeatherSpec", "read_weather"]

WEATHER_KEYS = (
    "wind_m_s",
    "wind_from_deg",
    "gust_m_s",
    "turbulence",
    "csv",
    "hysteresis_m_s",
    "compensate",
)
WEATHER_VEHICLE_KEYS = ("droplet", "max_wind_m_s")  # read from [vehicles]
# (key, value as written) -> (the path as resolved, the file's text): the loader's side-file reader
ReadSideFile = Callable[[str, Any], tuple[str, str]]


@dataclass(frozen=True, eq=False)
class WeatherSpec:
    """The wind a mission flies in, its droplets' class, release height (m) and wind limit (m/s,
    None: no limit). `hysteresis_m_s`: spraying resumes only below the limit minus this;
    `compensate`: the planner aims upwind and keeps the drift out of the no-spray zones."""

    wind: Wind | WindSeries = Wind()
    droplet: str = "medium"
    release_height_m: float = 4.0
    max_wind_m_s: float | None = None
    hysteresis_m_s: float = 0.5
    csv: str | None = None
    compensate: bool = True

    def __post_init__(self) -> None:
        if self.droplet not in SETTLING_M_S:
            raise ConfigError("vehicles.droplet", self.droplet, f"must be one of {', '.join(SETTLING_M_S)}")
        if self.max_wind_m_s is not None:
            positive("vehicles.max_wind_m_s", self.max_wind_m_s)
        nonneg("weather.hysteresis_m_s", self.hysteresis_m_s)
        boolean("weather.compensate", self.compensate)

    @property
    def drift(self) -> DriftModel:
        """The team's drift model (its droplets at its flying height)."""
        return DriftModel(self.droplet, self.release_height_m)

    @property
    def turbulence(self) -> float:
        return float(self.wind.turbulence)

    @property
    def calm(self) -> bool:
        """No wind ever: the truth and the planner skip drift altogether."""
        if isinstance(self.wind, Wind):
            return self.wind.wind_m_s == 0.0
        return bool(np.all(np.asarray(self.wind.rows)[:, 1] == 0.0))

    def vector(self, t_s: float) -> np.ndarray:
        """The wind's vector (m/s, local x east / y north) at mission time `t_s`."""
        return self.wind.vector(t_s)

    def summary(self, t_s: float = 0.0) -> dict[str, Any]:
        """The weather as the record and decisions.jsonl carry it."""
        speed, frm = self.wind.at(t_s)
        out: dict[str, Any] = {"wind_m_s": speed, "wind_from_deg": frm, "turbulence": self.turbulence}
        if isinstance(self.wind, Wind):
            out["gust_m_s"] = float(self.wind.gust_m_s)
        if self.csv is not None:
            out["csv"] = self.csv
        out["droplet"] = self.droplet
        out["max_wind_m_s"] = self.max_wind_m_s
        return out


def _number(key: str, value: Any, default: float) -> float:
    """A weather number as written (bools and strings refused by name)."""
    return default if value is None else real(key, value)


def read_weather(
    data: Any,
    vehicle_keys: Mapping[str, Any],
    *,
    release_height_m: float,
    product_max_wind_m_s: float | None,
    read_side_file: ReadSideFile,
) -> WeatherSpec:
    """[weather] (absent: calm) with `vehicles.droplet` / `vehicles.max_wind_m_s` -> WeatherSpec."""
    table = {} if data is None else data
    if not isinstance(table, Mapping):
        raise ConfigError("weather", str(data)[:40], "must be a table")
    for k in table:
        if k not in WEATHER_KEYS:
            raise ConfigError(
                f"weather.{k}", table[k], f"unknown key (known here: {', '.join(WEATHER_KEYS)})"
            )
    turbulence = _number("weather.turbulence", table.get("turbulence"), 0.0)
    csv = None
    if "csv" in table:
        clash = [k for k in ("wind_m_s", "wind_from_deg", "gust_m_s") if k in table]
        if clash:
            raise ConfigError(
                f"weather.{clash[0]}", table[clash[0]], "give either weather.csv or a steady wind"
            )
        string("weather.csv", table["csv"])
        csv, text = read_side_file("weather.csv", table["csv"])
        if not math.isfinite(turbulence) or turbulence < 0:
            raise ConfigError("weather.turbulence", turbulence, "must be finite and >= 0")
        wind: Wind | WindSeries = WindSeries.from_csv(csv, text, turbulence)
    else:
        wind = Wind(
            _number("weather.wind_m_s", table.get("wind_m_s"), 0.0),
            _number("weather.wind_from_deg", table.get("wind_from_deg"), 0.0),
            _number("weather.gust_m_s", table.get("gust_m_s"), 0.0),
            turbulence,
        )
    droplet = string("vehicles.droplet", vehicle_keys.get("droplet", "medium"))
    limits = [float(product_max_wind_m_s)] if product_max_wind_m_s is not None else []
    if "max_wind_m_s" in vehicle_keys:
        limits.append(positive("vehicles.max_wind_m_s", vehicle_keys["max_wind_m_s"]))
    return WeatherSpec(
        wind,
        droplet,
        float(release_height_m),
        min(limits) if limits else None,
        _number("weather.hysteresis_m_s", table.get("hysteresis_m_s"), 0.5),
        csv,
        boolean("weather.compensate", table.get("compensate", True)),
    )
