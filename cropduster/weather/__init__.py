"""Weather: the wind a mission flies in (constant or a time series) and the spray drift it
causes (where a release lands, and how much of it lands off target)."""

from cropduster.weather.drift import SETTLING_M_S, DriftModel, deposit_fractions, drift_offset_m
from cropduster.weather.wind import Wind, WindSeries, wind_vector

__all__ = [
    "SETTLING_M_S",
    "DriftModel",
    "Wind",
    "WindSeries",
    "deposit_fractions",
    "drift_offset_m",
    "wind_vector",
]
