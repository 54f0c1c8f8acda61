"""Spray drift: where a release lands in the wind, and how much of it lands off target.

A droplet released at height h falls at its settling (terminal) speed v_s, so it is in the air
for h / v_s seconds and the wind u carries it ``h * u / v_s`` downwind (a still release: no
entrainment, no evaporation). Turbulence of intensity I moves it about that mean by a velocity
of std I |u| over the same time, so its landing point scatters with std ``I |u| h / v_s``; the
deposit is the footprint disc shifted downwind and grown to ``sqrt(R^2 + (2 sigma)^2)``, a
uniform disc holding the same mass.

Settling speeds (m/s) are those of water droplets in still air at the volume median diameter
of each ASABE S572.1 class (fine ~150 µm, medium ~250 µm, coarse ~350 µm), interpolated from
Gunn & Kinzer (1949), *J. Meteorol.* 6, 243-248 (0.27 m/s at 100 µm, 0.72 at 200, 1.17 at 300,
1.62 at 400).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np
import shapely
from shapely.geometry import Point
from shapely.geometry.base import BaseGeometry

from cropduster.errors import ConfigError

__all__ = ["SETTLING_M_S", "DriftModel", "drift_offset_m"]

SETTLING_M_S = {"fine": 0.50, "medium": 0.95, "coarse": 1.40}
_DISC_SEGMENTS = 16  # quarter-circle segments of the disc polygon (area within 0.2 % of pi r^2)


def drift_offset_m(height_m: float, wind_m_s: np.ndarray, settling_m_s: float) -> np.ndarray:
    """How far downwind (m, local frame) a still release from `height_m` lands: h u / v_s."""
    return np.asarray(wind_m_s, dtype=float) * (float(height_m) / float(settling_m_s))


@dataclass(frozen=True)
class DriftModel:
    """Drift of one drone team's spray: its droplet class and release height (m)."""

    droplet: str = "medium"
    release_height_m: float = 4.0

    def __post_init__(self) -> None:
        if self.droplet not in SETTLING_M_S:
            raise ConfigError("vehicles.droplet", self.droplet, f"must be one of {', '.join(SETTLING_M_S)}")
        h = float(self.release_height_m)
        if not math.isfinite(h) or h < 0:
            raise ConfigError("vehicles.altitude_m", self.release_height_m, "must be finite and >= 0")

    @property
    def settling_m_s(self) -> float:
        return SETTLING_M_S[self.droplet]

    @property
    def fall_time_s(self) -> float:
        return float(self.release_height_m) / self.settling_m_s

    def offset_m(self, wind_m_s: np.ndarray) -> np.ndarray:
        """The mean landing offset of a release (m, local frame)."""
        return drift_offset_m(self.release_height_m, wind_m_s, self.settling_m_s)

    def scatter_m(self, wind_m_s: np.ndarray, turbulence: float) -> float:
        """Std (m) of the landing point about the mean offset."""
        return float(turbulence) * float(np.hypot(*np.asarray(wind_m_s, dtype=float))) * self.fall_time_s

    def landing(
        self, position_m: np.ndarray, radius_m: float, wind_m_s: np.ndarray, turbulence: float = 0.0
    ) -> tuple[np.ndarray, float]:
        """(centre m, radius m) of the deposit disc of a footprint of `radius_m` at `position_m`."""
        centre = np.asarray(position_m, dtype=float) + self.offset_m(wind_m_s)
        sigma = self.scatter_m(wind_m_s, turbulence)
        return centre, math.sqrt(float(radius_m) ** 2 + (2.0 * sigma) ** 2)

    def aim(self, wanted_m: np.ndarray, wind_m_s: np.ndarray) -> np.ndarray:
        """Where to release so that the deposit's centre lands at `wanted_m`: upwind by the offset."""
        return np.asarray(wanted_m, dtype=float) - self.offset_m(wind_m_s)


def deposit_fractions(
    centre_m: np.ndarray, radius_m: float, targets: Mapping[str, BaseGeometry]
) -> dict[str, float]:
    """The fraction of a uniform deposit disc that lands in each target region (the fractions of
    overlapping targets each count the overlap). A point deposit (radius 0) is all or nothing."""
    x, y = (float(c) for c in centre_m)
    if radius_m <= 0:
        p = Point(x, y)
        return {k: float(g.covers(p)) for k, g in targets.items()}
    disc = Point(x, y).buffer(radius_m, quad_segs=_DISC_SEGMENTS)
    area = disc.area
    return {
        k: (float(shapely.intersection(disc, g).area) / area if disc.intersects(g) else 0.0)
        for k, g in targets.items()
    }
