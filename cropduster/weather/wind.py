"""The wind: speed (m/s) and the direction it blows *from* (meteorological, degrees clockwise
from north), constant or a time series, as a vector in the field's local frame (x east, y north).

A wind from 270° (a westerly) blows toward the east: its vector is (+speed, 0).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from cropduster.errors import ConfigError

__all__ = ["Wind", "WindSeries", "wind_vector"]


def wind_vector(speed_m_s: float, from_deg: float) -> np.ndarray:
    """The air's velocity (m/s, local x east / y north) for a wind of `speed_m_s` from `from_deg`."""
    a = math.radians(from_deg)
    return np.array([-speed_m_s * math.sin(a), -speed_m_s * math.cos(a)])


def _check(key: str, speed: float, from_deg: float) -> tuple[float, float]:
    s, d = float(speed), float(from_deg)
    if not math.isfinite(s) or s < 0:
        raise ConfigError(f"{key}.wind_m_s", speed, "must be a finite speed >= 0 (m/s)")
    if not math.isfinite(d) or not 0.0 <= d <= 360.0:
        raise ConfigError(f"{key}.wind_from_deg", from_deg, "must be in 0..360 (degrees from north)")
    return s, d


@dataclass(frozen=True)
class Wind:
    """A steady wind with gusts and turbulence. `turbulence` is the intensity (std of the wind's
    fluctuation over its mean speed, 0.1-0.3 over crops); `gust_m_s` the peak above the mean."""

    wind_m_s: float = 0.0
    wind_from_deg: float = 0.0
    gust_m_s: float = 0.0
    turbulence: float = 0.0

    def __post_init__(self) -> None:
        _check("weather", self.wind_m_s, self.wind_from_deg)
        for key in ("gust_m_s", "turbulence"):
            v = float(getattr(self, key))
            if not math.isfinite(v) or v < 0:
                raise ConfigError(f"weather.{key}", getattr(self, key), "must be finite and >= 0")

    def at(self, t_s: float) -> tuple[float, float]:
        """(speed m/s, from degrees) at mission time `t_s`."""
        return float(self.wind_m_s), float(self.wind_from_deg)

    def vector(self, t_s: float) -> np.ndarray:
        return wind_vector(*self.at(t_s))


@dataclass(frozen=True, eq=False)
class WindSeries:
    """A measured or forecast wind: rows (t_s, wind_m_s, wind_from_deg), times strictly rising.
    Between rows the vector is interpolated linearly (so a veer through north is not a 360° turn);
    before the first and after the last row the end rows hold."""

    rows: Sequence[tuple[float, float, float]]
    turbulence: float = 0.0
    source: str = "weather.series"
    _t: np.ndarray = field(init=False, repr=False, default_factory=lambda: np.zeros(0))
    _vec: np.ndarray = field(init=False, repr=False, default_factory=lambda: np.zeros((0, 2)))

    def __post_init__(self) -> None:
        arr = np.asarray(self.rows, dtype=float)
        if arr.ndim != 2 or arr.shape[1] != 3 or len(arr) == 0:
            raise ConfigError(self.source, f"shape {arr.shape}", "needs rows of t_s, wind_m_s, wind_from_deg")
        for k, (t, s, d) in enumerate(arr.tolist()):
            if not math.isfinite(t):
                raise ConfigError(f"{self.source} row {k + 1}", t, "t_s must be finite")
            _check(f"{self.source} row {k + 1}", s, d)
        dt = np.diff(arr[:, 0])
        if (dt <= 0).any():
            k = int(np.flatnonzero(dt <= 0)[0]) + 2
            raise ConfigError(
                f"{self.source} row {k}",
                float(arr[k - 1, 0]),
                "t_s must rise strictly (the series is not monotone in time)",
            )
        object.__setattr__(self, "rows", arr)
        vec = np.array([wind_vector(s, d) for _, s, d in arr])
        object.__setattr__(self, "_t", arr[:, 0].copy())
        object.__setattr__(self, "_vec", vec)

    def vector(self, t_s: float) -> np.ndarray:
        t, vec = self._t, self._vec
        return np.array([np.interp(t_s, t, vec[:, 0]), np.interp(t_s, t, vec[:, 1])])

    def at(self, t_s: float) -> tuple[float, float]:
        u, v = self.vector(t_s)
        speed = math.hypot(u, v)
        from_deg = math.degrees(math.atan2(-u, -v)) % 360.0 if speed > 0 else 0.0
        return speed, from_deg

    @classmethod
    def from_csv(cls, path: str, text: str, turbulence: float = 0.0) -> WindSeries:
        """A CSV of `t_s,wind_m_s,wind_from_deg` rows (an optional header line of those names)."""
        rows = []
        for n, line in enumerate(text.splitlines(), 1):
            line = line.strip()
            header = n == 1 and line.replace(" ", "") == "t_s,wind_m_s,wind_from_deg"
            if not line or line.startswith("#") or header:
                continue
            parts = line.split(",")
            try:
                values = [float(p) for p in parts]
            except ValueError:
                raise ConfigError(
                    f"{path}:{n}", line[:40], "must be t_s,wind_m_s,wind_from_deg numbers"
                ) from None
            if len(parts) != 3:
                raise ConfigError(f"{path}:{n}", line[:40], "needs 3 columns: t_s,wind_m_s,wind_from_deg")
            rows.append((values[0], values[1], values[2]))
        return cls(rows, turbulence, source=path)
