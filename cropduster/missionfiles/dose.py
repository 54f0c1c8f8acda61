"""A sortie's dose per metre of track (`[plan] dose = "metre"`): each spray leg's PWM is its rate
per metre at the sortie's reference ground speed (CDG_DOSE_SPD), and the pump guard on board
holds the pump at off + (PWM - off) x ground speed / CDG_DOSE_SPD in AUTO, at most the output's
SERVOn_MAX (cropduster/onboard/pump_guard.lua). A leg then releases its rate x its metres however
slowly AUTO flies it, except while the pump is at its top (the leg's rate x the speed above the
full flow), which the release here takes off, sampled along the leg's modelled S-curve."""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from cropduster.missionfiles.waypoint_model import Profile

__all__ = ["MIN_DOSE_SPEED_M_S", "per_metre", "released"]

MIN_DOSE_SPEED_M_S = 0.1  # the lowest reference speed: a finer PWM per leg than 1/20 of full
SAMPLE_S = 0.05  # the step along a leg's S-curve where the pump may reach its top


def per_metre(
    level: np.ndarray, sim_dt: np.ndarray, lengths: np.ndarray, levels: int, us_per_level: float
) -> tuple[np.ndarray, float]:
    """The written levels (floats, whole microseconds of PWM) and the reference speed (m/s, a
    multiple of 0.01) for the closed loop's release on each leg (``level`` x ``sim_dt``) spread
    over its ``lengths``: the speed is the highest at which no leg's level passes full (at least
    `MIN_DOSE_SPEED_M_S`); rounding to microseconds is carried from leg to leg."""
    on = (level > 0) & (lengths > 1e-3)
    rho = np.zeros(len(level))  # level-seconds per metre
    rho[on] = level[on] * sim_dt[on] / lengths[on]
    top = float(np.max(rho)) if on.any() else 0.0
    speed = max(MIN_DOSE_SPEED_M_S, math.floor(levels / top * 100.0) / 100.0) if top > 0 else 1.0
    out = np.zeros(len(level))
    carry = 0.0  # microsecond-metres owed
    for k in np.flatnonzero(on):
        want = float(rho[k]) * speed * us_per_level * float(lengths[k]) + carry
        us = min(float(round(want / float(lengths[k]))), levels * us_per_level)
        out[k] = us / us_per_level
        carry = want - us * float(lengths[k])
    return out, speed


def released(
    written: np.ndarray, profiles: Sequence[Profile | None], speed: float, levels: int
) -> np.ndarray:
    """Level-seconds each leg releases as the guard doses it: written / speed x its metres, less
    what the top of the pump (``levels``) cuts while the S-curve is fast."""
    out = np.zeros(len(written))
    for k, prof in enumerate(profiles):
        w = float(written[k])
        if w <= 0 or prof is None or prof.length_m <= 0:
            continue
        out[k] = w / speed * prof.length_m
        if w * prof.peak_m_s / speed > levels:
            t = np.arange(0.5 * SAMPLE_S, prof.duration_s, SAMPLE_S)
            v = np.array([prof.at(float(x))[1] for x in t])
            out[k] -= float(np.sum(np.maximum(w * v / speed - levels, 0.0)) * SAMPLE_S)
    return out
