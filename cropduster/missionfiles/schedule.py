"""One sortie's mission items, timed by how ArduCopter flies AUTO (the measured waypoint model,
`cropduster.missionfiles.waypoint_model`), with a dose per leg that does not depend on how long
AUTO takes.

Per leg: the speed (DO_CHANGE_SPEED, 0.1 m/s steps) whose S-curve leg reaches the waypoint at
its simulated time, a whole-second hold when even the slowest speed is early; the leg's PWM
level is scaled by simulated / flown duration, so each leg releases what the closed loop
released there however long AUTO takes over it (a late leg gets a lower PWM). A leg AUTO
starts before its first end is reached takes its speed only as SCurve allows a leg under way
(`WaypointModel.changed`): the speed is then written a waypoint earlier when the leg there keeps
its own either way, else a 1 s hold stops the copter first when that costs less. The flown times
and levels come back with the items: the prediction and the summary use them. A sortie's
release is held below its tank less `TANK_MARGIN` (levels cut from the last spray leg back).
With `[plan] dose = "metre"` each leg's PWM is its rate per metre at the sortie's reference
speed instead (`cropduster.missionfiles.dose`; the pump guard scales it by ground speed), and
the levels that come back are each leg's release over its flown time."""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from cropduster.choices import DoseBasis
from cropduster.config import Mission
from cropduster.link.codec import mavlink as M
from cropduster.missionfiles import dose as per_m
from cropduster.missionfiles.items import FRAME_MISSION, FRAME_RELATIVE, MissionItem
from cropduster.missionfiles.waypoint_model import ARDUCOPTER, Profile, WaypointModel

__all__ = [
    "MIN_SPEED_M_S",
    "SPEED_QUANTUM_M_S",
    "TANK_MARGIN",
    "Timed",
    "sortie_items",
    "release",
    "rtl_s",
    "land_s",
]

MIN_SPEED_M_S = 0.2  # ArduCopter's WPNAV_SPEED floor (20 cm/s); slower legs fly this and hold
SPEED_QUANTUM_M_S = 0.1  # DO_CHANGE_SPEED in steps of this
TANK_MARGIN = 0.03  # the model's error budget: a sortie plans at most 97 % of its tank
STOP_S = 1.0  # the shortest hold (NAV_WAYPOINT p1, whole seconds): it makes the copter stop
NAN = math.nan
Where = Callable[[float, float], tuple[float, float]]  # local (x, y) m -> (lat, lon) degrees
# RTL on ArduCopter 4.7 (copter.parm defaults), measured on SITL from 4 m, 117 m out: climb to
# RTL_ALT 15 m at WPNAV_SPEED_UP 2.5 m/s, return at WPNAV_SPEED, RTL_LOIT_TIME 5 s, descend at
# WPNAV_SPEED_DN 1.5 m/s to LAND_ALT_LOW 10 m, then LAND_SPEED 0.5 m/s; disarmed ~3 s after
RTL_ALT_M, UP_M_S, LOITER_S, DN_M_S, LOW_M, LAND_M_S = 15.0, 2.5, 5.0, 1.5, 10.0, 0.5
RTL_SPEED_M_S, RTL_START_S, DISARM_S = 10.0, 1.0, 3.2


def land_s(alt_m: float) -> float:
    """Seconds from the last waypoint to disarmed by NAV_LAND there (LAND_SPEED below
    LAND_ALT_LOW, WPNAV_SPEED_DN above it)."""
    return max(alt_m - LOW_M, 0.0) / DN_M_S + min(alt_m, LOW_M) / LAND_M_S + DISARM_S


def rtl_s(distance_m: float, alt_m: float, model: WaypointModel = ARDUCOPTER) -> float:
    """Seconds from the last waypoint to disarmed by RTL (to the nearest rally point or home)."""
    climb = max(RTL_ALT_M - alt_m, 0.0) / UP_M_S
    top = max(RTL_ALT_M, alt_m)
    descend = max(top - LOW_M, 0.0) / DN_M_S + min(top, LOW_M) / LAND_M_S
    back = model.profile(distance_m, RTL_SPEED_M_S).duration_s
    return RTL_START_S + climb + back + LOITER_S + descend + DISARM_S


@dataclass(frozen=True)
class Timed:
    """A sortie as it will be flown: items (after home), vertex times (s after MISSION_START,
    when AUTO reaches each vertex) and the level of each segment as released (as written when
    the dose follows time); the reference speed of a dose per metre (CDG_DOSE_SPD, 0: none)."""

    items: list[MissionItem]
    t_s: np.ndarray
    level: np.ndarray
    dose_speed_m_s: float = 0.0


def release(t_s: np.ndarray, level: np.ndarray, levels: int, mission: Mission) -> float:
    """Model amount released by levels held over the segments' times (PWM x time)."""
    cap = float(mission.vehicles.spray_max_rate)
    return float(np.sum(level / levels * cap * np.diff(t_s)) / float(mission.field.time_scale_s))


def _pick_speed(interval: Callable[[float], float], vmax: float, left: float) -> float:
    """The slowest 0.1 m/s speed whose leg (``interval(v)`` s) arrives within ``left`` s
    (vmax when none does)."""
    lo, hi = MIN_SPEED_M_S, vmax
    if interval(lo) <= left:
        return lo
    if interval(hi) > left:
        return hi
    for _ in range(40):  # the interval falls as the speed rises
        mid = (lo + hi) / 2
        if interval(mid) > left:
            lo = mid
        else:
            hi = mid
    return min(vmax, math.ceil(hi / SPEED_QUANTUM_M_S - 1e-9) * SPEED_QUANTUM_M_S)


def _turn(a: np.ndarray | None, b: np.ndarray) -> float:
    """The change of direction (radians) from leg vector ``a`` to ``b``."""
    if a is None:
        return math.pi
    na, nb = float(np.linalg.norm(a)), float(np.linalg.norm(b))
    if na <= 0 or nb <= 0:
        return math.pi
    return math.acos(max(-1.0, min(1.0, float(np.dot(a, b)) / (na * nb))))


@dataclass(frozen=True)
class _Ran:
    """A leg of pass 1 that may run into the next: its index, its S-curve as built (at the
    speed in force as the leg before it began) and as flown, its vector, and whether it was
    built under way (a fast waypoint's next leg, so a speed change reaches it as SCurve allows)."""

    k: int
    built: Profile
    flown: Profile
    vec: np.ndarray
    under_way: bool


def _as_flown(
    model: WaypointModel, length: float, v: float, vec: np.ndarray, last: _Ran | None, written: np.ndarray
) -> tuple[Profile, float, Profile]:
    """Leg ``length`` m with speed ``v`` as AUTO flies it: its profile, its overlap with
    ``last`` and its profile as built. A leg under way that would not take ``v`` gets it
    written before the last waypoint instead (``written[last.k] = v``: then it is built at
    ``v``) when the last leg keeps its own speed either way (docs/autopilot-notes.md
    #auto-waypoint-timing)."""
    wished = model.profile(length, v)
    if last is None or length <= 1e-3:
        return wished, 0.0, wished
    turn = _turn(last.vec, vec)
    base = float(written[last.k])
    prof, ov = model.flown(length, v, last.flown, turn, base)
    if ov <= 0:
        return prof, ov, prof
    if last.under_way and abs(prof.duration_s - wished.duration_s) > 1e-6:
        moved = model.changed(last.built, v)
        if abs(moved.duration_s - last.flown.duration_s) < 1e-6 and moved.peak_m_s == last.flown.peak_m_s:
            written[last.k] = v
            prof, ov = model.flown(length, v, last.flown, turn, v)
            return prof, ov, wished
    return prof, ov, model.profile(length, base)


def sortie_items(
    t_s: np.ndarray,
    xy_m: np.ndarray,
    level: np.ndarray,
    first: bool,
    home_m: np.ndarray,
    mission: Mission,
    levels: int,
    where: Where,
    model: WaypointModel = ARDUCOPTER,
    land_m: np.ndarray | None = None,
) -> Timed:
    """Items of one sortie (pump off, NAV_TAKEOFF, per segment spray / speed / waypoint, pump
    off, RTL; NAV_LAND at ``land_m``, its refill station, when given), timed by ``model``;
    ``home_m`` is where it takes off, ``where(x, y)`` -> (lat, lon)."""
    veh, p = mission.vehicles, mission.plan
    alt, vmax = float(veh.altitude_m), float(veh.max_speed_m_s)
    tank = float(p.tank if p.tank is not None else veh.payload) * (1 - TANK_MARGIN)
    n = len(level)
    lengths = np.linalg.norm(np.diff(xy_m, axis=0), axis=1)
    # pass 1: speeds (as written), holds and when each vertex is reached
    written, holds, flown = np.zeros(n), np.zeros(n), np.zeros(n + 1)
    profiles: list[Profile | None] = [None] * n  # each leg's S-curve as flown
    starts = np.zeros(n)  # when each leg's S-curve starts (s after MISSION_START)
    clock = float(p.takeoff_s)
    prev: _Ran | None = None  # the last leg, when it may run into the next
    pre: list[MissionItem] = []
    if not first:  # from home to where the last tankful ran out, at full speed
        clock += model.interval(float(np.linalg.norm(xy_m[0] - home_m)), vmax, 0.0)[0]
        pre = [
            _speed(vmax),
            MissionItem(M.MAV_CMD_NAV_WAYPOINT, FRAME_RELATIVE, (0.0, 0.0, 0.0, NAN), *where(*xy_m[0]), alt),
        ]
    flown[0] = clock
    for k in range(n):
        length = float(lengths[k])
        vec = xy_m[k + 1] - xy_m[k]
        last = prev

        def taken(v: float, length: float = length, vec: np.ndarray = vec, last: _Ran | None = last) -> float:
            """The leg's time at ``v`` were the speed taken in full (the schedule's wish)."""
            prof = model.profile(length, v)
            ov = model.overlap_s(last.flown, prof, _turn(last.vec, vec)) if last else 0.0
            return prof.duration_s - ov

        if first:
            v = _pick_speed(taken, vmax, float(t_s[k + 1]) - clock)
        else:  # a later sortie keeps the simulated speeds (it cannot be on the old schedule)
            dt = float(t_s[k + 1] - t_s[k])
            v = min(max(length / dt if dt > 0 else vmax, MIN_SPEED_M_S), vmax)
            v = max(MIN_SPEED_M_S, round(v / SPEED_QUANTUM_M_S) * SPEED_QUANTUM_M_S)
        written[k] = v
        prof, ov, built = _as_flown(model, length, v, vec, last, written)
        wished = model.profile(length, v)
        if last is not None and ov > 0 and abs(wished.duration_s - prof.duration_s) > STOP_S + ov:
            # a leg under way far from its speed: a stop at the last waypoint (a hold) costs
            # less, and this leg then starts from rest at its speed
            holds[last.k] = STOP_S
            flown[last.k + 1 : k + 1] += STOP_S
            clock += STOP_S
            prof, ov, built = wished, 0.0, wished
        if ov > 0 and last is not None:  # the waypoint before is reached half way through the overlap
            flown[last.k + 1 : k + 1] -= ov / 2
        travel = prof.duration_s - ov if length > 1e-3 else 0.0
        hold = max(0.0, math.floor(float(t_s[k + 1]) - clock - travel)) if first else 0.0
        if length <= 1e-3 and hold < 1.0:
            hold = 0.0
        holds[k] = hold
        profiles[k] = prof if length > 1e-3 else None
        starts[k] = flown[k] - ov / 2 if ov > 0 else flown[k]
        clock += travel + hold
        flown[k + 1] = clock
        if length > 1e-3:
            prev = None if hold >= 1.0 else _Ran(k, built, prof, vec, ov > 0)
        elif hold >= 1.0:
            prev = None
    if p.dose == DoseBasis.METRE:
        return _per_metre(
            level,
            t_s,
            flown,
            np.diff(xy_m, axis=0),
            profiles,
            starts,
            pre,
            written,
            holds,
            xy_m,
            mission,
            levels,
            where,
            first,
            tank,
            land_m,
        )
    # the dose: each leg's simulated release at the flown duration, within the tank
    sprayer = p.spray == "sprayer"  # AC_Sprayer doses by distance: on/off, not scaled
    lv = level.astype(int).copy() if sprayer else _dose(level, np.diff(t_s), np.diff(flown), levels)
    while release(flown, lv, levels, mission) > tank and lv.any():
        cut = int(np.flatnonzero(lv)[-1])
        lv[cut] = 0 if sprayer else lv[cut] - 1
    items = _emit(pre, lengths, written, holds, lv, xy_m, mission, levels, where, first)
    return Timed(_landing(items, land_m, where), flown, lv)


def _landing(items: list[MissionItem], land_m: np.ndarray | None, where: Where) -> list[MissionItem]:
    """The last item (RTL) as NAV_LAND at ``land_m``, the refill station, when given."""
    if land_m is not None:
        lat, lon = where(float(land_m[0]), float(land_m[1]))
        items[-1] = MissionItem(M.MAV_CMD_NAV_LAND, FRAME_RELATIVE, (0.0, 0.0, 0.0, NAN), lat, lon, 0.0)
    return items


def _per_metre(
    level: np.ndarray,
    t_s: np.ndarray,
    flown: np.ndarray,
    vecs: np.ndarray,
    profiles: list[Profile | None],
    starts: np.ndarray,
    pre: list[MissionItem],
    written: np.ndarray,
    holds: np.ndarray,
    xy_m: np.ndarray,
    mission: Mission,
    levels: int,
    where: Where,
    first: bool,
    tank: float,
    land_m: np.ndarray | None,
) -> Timed:
    """The sortie dosed per metre: each leg's rate per metre of its modelled track at the
    reference speed as its PWM, its release (`dose.released`, on the modelled ground speed) as
    the level over its flown time, within the tank (a level at a time off the last spray leg
    back)."""
    p = mission.plan
    us = (p.pwm_full - p.pwm_off) / levels
    t, gs = per_m.track_speed(profiles, vecs, starts, float(flown[-1]))
    leg = per_m.leg_of(t, flown)
    pwm_lv, ref = per_m.per_metre(level, np.diff(t_s), per_m.track_m(gs, leg, len(level)), levels, us)
    fl_dt = np.maximum(np.diff(flown), 1e-9)

    def as_released() -> np.ndarray:
        return per_m.released(pwm_lv, gs, leg, ref, levels) / fl_dt

    lv = as_released()
    while release(flown, lv, levels, mission) > tank and pwm_lv.any():
        cut = int(np.flatnonzero(pwm_lv)[-1])
        pwm_lv[cut] = max(0.0, pwm_lv[cut] - 1.0)
        lv = as_released()
    lengths = np.linalg.norm(np.diff(xy_m, axis=0), axis=1)
    items = _emit(pre, lengths, written, holds, pwm_lv, xy_m, mission, levels, where, first)
    return Timed(_landing(items, land_m, where), flown, lv, ref)


def _dose(level: np.ndarray, sim_dt: np.ndarray, fl_dt: np.ndarray, levels: int) -> np.ndarray:
    """Whole levels whose release over the flown durations is the simulated one's (level x
    time), the rounding carried from one spray leg to the next so that it does not add up."""
    out = np.zeros(len(level), dtype=int)
    carry = 0.0  # level-seconds still owed (or given too much)
    for k in np.flatnonzero(level > 0):
        want = float(level[k]) * float(sim_dt[k]) + carry
        if fl_dt[k] <= 1e-9:
            continue
        out[k] = int(np.clip(round(want / float(fl_dt[k])), 0, levels))
        carry = want - out[k] * float(fl_dt[k])
    return out


def _speed(v: float) -> MissionItem:
    """DO_CHANGE_SPEED: ground speed ``v`` m/s, throttle unchanged."""
    return MissionItem(M.MAV_CMD_DO_CHANGE_SPEED, FRAME_MISSION, (1.0, float(v), -1.0, 0.0))


def _emit(
    pre: list[MissionItem],
    lengths: np.ndarray,
    written: np.ndarray,
    holds: np.ndarray,
    lv: np.ndarray,
    xy_m: np.ndarray,
    mission: Mission,
    levels: int,
    where: Where,
    first: bool,
) -> list[MissionItem]:
    """Pass 2: the items: before each leg's waypoint a spray command where the level changes
    and a DO_CHANGE_SPEED where the speed does. (Each speed one waypoint earlier, for the legs
    AUTO starts before their first end is reached, made SITL fly the demo sortie 12 % longer
    and release 19 % more: docs/autopilot-notes.md#a-planned-sortie-on-sitl.)"""
    veh, p = mission.vehicles, mission.plan
    alt = float(veh.altitude_m)
    sprayer = p.spray == "sprayer"

    def spray(level: float) -> MissionItem:
        if sprayer:
            return MissionItem(M.MAV_CMD_DO_SPRAYER, FRAME_MISSION, (1.0 if level > 0 else 0.0, 0, 0, 0))
        pwm = p.pwm_off + round(level * (p.pwm_full - p.pwm_off) / levels)
        return MissionItem(M.MAV_CMD_DO_SET_SERVO, FRAME_MISSION, (float(veh.pump_servo), float(pwm), 0, 0))

    n = len(lv)
    has_wp = [bool(lengths[k] > 1e-3 or holds[k] >= 1.0) for k in range(n)]
    hlat, hlon = where(*xy_m[0]) if first else (0.0, 0.0)
    # the pump off first: DO items before the takeoff run at MISSION_START, on the ground
    items = [
        spray(0),
        MissionItem(M.MAV_CMD_NAV_TAKEOFF, FRAME_RELATIVE, (0.0, 0.0, 0.0, NAN), hlat, hlon, alt),
    ] + pre
    cur_level, cur_speed = 0.0, float(veh.max_speed_m_s) if not first else math.nan
    for k in range(n):
        if ((lv[k] > 0) != (cur_level > 0)) if sprayer else lv[k] != cur_level:
            items.append(spray(float(lv[k])))
        cur_level = float(lv[k])
        if lengths[k] > 1e-3 and (math.isnan(cur_speed) or abs(written[k] - cur_speed) > 1e-9):
            items.append(_speed(float(written[k])))
            cur_speed = float(written[k])
        if has_wp[k]:
            items.append(
                MissionItem(
                    M.MAV_CMD_NAV_WAYPOINT,
                    FRAME_RELATIVE,
                    (float(holds[k]), 0.0, 0.0, NAN),
                    *where(*xy_m[k + 1]),
                    alt,
                )
            )
    if cur_level:
        items.append(spray(0))
    items.append(MissionItem(M.MAV_CMD_NAV_RETURN_TO_LAUNCH, FRAME_MISSION))
    return items
