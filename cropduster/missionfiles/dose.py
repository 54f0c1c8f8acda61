"""A sortie's dose per metre of track (`[plan] dose = "metre"`): each spray leg's PWM is its rate
per metre at the sortie's reference ground speed (CDG_DOSE_SPD), and the pump guard on board
holds the pump at off + (PWM - off) x ground speed / CDG_DOSE_SPD in AUTO, at most the output's
SERVOn_MAX (cropduster/onboard/pump_guard.lua). A leg then releases its rate x its metres however
slowly AUTO flies it, except while the pump is at its top (the leg's rate x the speed above the
full flow). Both come from the sortie's modelled ground speed (`track_speed`: the legs'
S-curves, those of a corner flown through added as vectors), each leg's samples running from
when the waypoint before it is reached (where its DO_SET_SERVO runs) to its own."""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from cropduster.missionfiles.waypoint_model import Profile

__all__ = ["MIN_DOSE_SPEED_M_S", "leg_of", "per_metre", "released", "track_m", "track_speed"]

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


def track_speed(
    profiles: Sequence[Profile | None], vecs: np.ndarray, starts: np.ndarray, t_end_s: float
) -> tuple[np.ndarray, np.ndarray]:
    """Sample times (s, every `SAMPLE_S`) and the ground speed AUTO flies then: each leg's
    S-curve from its start along its direction, the legs of a corner flown through added as
    vectors (so a corner is cut and its speed kept up)."""
    t = np.arange(0.5 * SAMPLE_S, max(t_end_s, SAMPLE_S), SAMPLE_S)
    vx, vy = np.zeros(len(t)), np.zeros(len(t))
    for prof, vec, t0 in zip(profiles, vecs, starts, strict=True):
        norm = float(np.linalg.norm(vec))
        if prof is None or norm <= 0:
            continue
        i0, i1 = np.searchsorted(t, [t0, t0 + prof.duration_s])
        v = np.array([prof.at(float(x) - t0)[1] for x in t[i0:i1]])
        vx[i0:i1] += v * vec[0] / norm
        vy[i0:i1] += v * vec[1] / norm
    return t, np.hypot(vx, vy)


def leg_of(t: np.ndarray, vertex_t: np.ndarray) -> np.ndarray:
    """The leg each sample falls in: leg k from vertex k's time (the DO items before its
    waypoint run as the waypoint before is reached) to vertex k + 1's; -1 outside."""
    k = np.searchsorted(vertex_t, t, side="right") - 1
    return np.where((k >= 0) & (k < len(vertex_t) - 1), k, -1)


def track_m(speed: np.ndarray, leg: np.ndarray, n: int) -> np.ndarray:
    """Metres flown in each of the ``n`` legs."""
    on = leg >= 0
    return np.bincount(leg[on], weights=speed[on] * SAMPLE_S, minlength=n)[:n]


def released(written: np.ndarray, speed: np.ndarray, leg: np.ndarray, ref: float, levels: int) -> np.ndarray:
    """Level-seconds each leg releases as the guard doses it: written x ground speed / ``ref``,
    at most full (``levels``), over the leg's samples."""
    n = len(written)
    on = leg >= 0
    flow = np.minimum(np.asarray(written)[leg[on]] * speed[on] / ref, levels)
    return np.bincount(leg[on], weights=flow * SAMPLE_S, minlength=n)[:n]
