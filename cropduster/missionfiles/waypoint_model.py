"""How ArduCopter 4.7 flies AUTO waypoints, as measured on SITL (docs/autopilot-notes.md
#auto-waypoint-timing): each leg is a jerk-limited (S-curve) move from rest to rest at the
leg's speed, WPNAV_ACCEL and WPNAV_JERK, its ramps as long as SCurve's raised-cosine jerk
pulses make them. After a waypoint without a hold the next leg's
S-curve starts while this one brakes, the two added (AC_WPNav's fast waypoints, SCurve's
turn-in), as early as its braking starts but no earlier than keeps the corner it cuts within
WPNAV_RADIUS of the waypoint; the waypoint is reached half way through that overlap (SITL:
0.1-0.3 m from it on the demo sortie's gentle turns, 1.54 m at a 124 degree corner; no
WPNAV_RADIUS early acceptance). Such a next leg is built at the speed in force when the leg
before it began; a DO_CHANGE_SPEED run at the waypoint reaches it only as SCurve's
set_speed_max allows a leg under way (`WaypointModel.changed`).

The plan schedules its legs with it (`cropduster.missionfiles.planning`) and the emulator's
AUTO flies its legs by it (sim/auto.py): replayed on two sorties SITL flew, the model's last
waypoint came 1.3 % (drone 1) and 1.6 % (drone 3) before SITL's."""

from __future__ import annotations

import math
from dataclasses import dataclass

__all__ = ["WaypointModel", "Profile", "ARDUCOPTER"]


def _ramp_s(dv: float, j: float, a: float, tj: float) -> float:
    """Seconds of an S-curve speed change by ``dv`` (m/s) as SCurve::calculate_path lays it out:
    raised-cosine jerk pulses of ``tj`` s around a constant jerk ``j`` (the acceleration up to
    ``a``); with ``tj`` 0 a plain jerk-limited ramp, 2 sqrt(dv / j)."""
    dv = abs(dv)
    if dv <= 0:
        return 0.0
    if dv <= a * (tj + a / j):  # the acceleration limit not reached
        return tj + math.sqrt(tj * tj + 4 * dv / j)
    return tj + a / j + dv / a


def _ramp_pieces(dv: float, j: float, a: float, tj: float) -> list[tuple[float, float]]:
    """(duration, jerk) pieces of that speed change by ``dv`` (signed): constant-jerk pieces of
    its duration whose acceleration peaks where SCurve's does (the same time, speed and
    distance: each raised-cosine rise is symmetric about its middle)."""
    sign, dv = (1.0 if dv >= 0 else -1.0), abs(dv)
    if dv <= 0:
        return []
    if dv <= a * (tj + a / j):
        h = _ramp_s(dv, j, a, tj) / 2
        return [(h, sign * dv / (h * h)), (h, -sign * dv / (h * h))]
    rise = tj + a / j
    return [(rise, sign * a / rise), (dv / a - rise, 0.0), (rise, -sign * a / rise)]


@dataclass(frozen=True)
class Profile:
    """A rest-to-rest S-curve of one leg: its length (m), peak speed (m/s: the speed it cruises
    at last and brakes from), duration and the duration of its braking (s); ``first_m_s`` > 0:
    it accelerated to that speed first, then changed to the peak (a DO_CHANGE_SPEED taken under
    way). `at(t)` gives the distance and speed along it."""

    length_m: float
    peak_m_s: float
    duration_s: float
    braking_s: float
    jerk: float
    accel: float
    first_m_s: float = 0.0
    jerk_time_s: float = 0.0

    def _phases(self) -> list[tuple[float, float]]:
        """(duration, jerk) pieces: accelerate (then change speed), cruise, brake."""
        v, j, a, tj = self.peak_m_s, self.jerk, self.accel, self.jerk_time_s
        if v <= 0:
            return []
        v0 = self.first_m_s if self.first_m_s > 0 else v
        up = _ramp_pieces(v0, j, a, tj) + _ramp_pieces(v - v0, j, a, tj)
        down = _ramp_pieces(-v, j, a, tj)
        cruise = self.duration_s - sum(d for d, _ in up) - self.braking_s
        return up + [(max(cruise, 0.0), 0.0)] + down

    def at(self, t: float) -> tuple[float, float]:
        """Distance (m) and speed (m/s) along the leg ``t`` s after its start."""
        s, v, _ = self.state(t)
        return s, v

    def state(self, t: float) -> tuple[float, float, float]:
        """Distance (m), speed (m/s) and acceleration (m/s^2) along the leg at ``t`` s."""
        if t <= 0 or self.length_m <= 0:
            return 0.0, 0.0, 0.0
        if t >= self.duration_s:
            return self.length_m, 0.0, 0.0
        s = v = a = 0.0
        for d, j in self._phases():
            h = min(d, t)
            s += v * h + a * h * h / 2 + j * h**3 / 6
            v += a * h + j * h * h / 2
            a += j * h
            t -= h
            if t <= 0:
                break
        return min(s, self.length_m), max(v, 0.0), a


@dataclass(frozen=True)
class WaypointModel:
    """ArduCopter's waypoint legs: WPNAV_ACCEL (m/s^2), WPNAV_JERK (m/s^3) and SCurve's jerk
    time (s: the raised-cosine jerk pulse, WPNAV_JERK pi / (2 snap) with snap half of
    WPNAV_JERK pi / (2 ATC_INPUT_TC), i.e. 2 ATC_INPUT_TC = 0.3 s at its 0.15 s default)."""

    accel: float = 2.5
    jerk: float = 1.0
    jerk_time_s: float = 0.3

    def _ramp(self, v: float) -> float:
        """Seconds from rest to ``v``, or of a change by ``v`` (SCurve's jerk pulses)."""
        return _ramp_s(v, self.jerk, self.accel, self.jerk_time_s)

    def profile(self, length_m: float, speed_m_s: float) -> Profile:
        """The leg of ``length_m`` at most ``speed_m_s``: a lower peak when too short."""
        if length_m <= 0 or speed_m_s <= 0:
            return Profile(0.0, 0.0, 0.0, 0.0, self.jerk, self.accel, 0.0, self.jerk_time_s)
        v = speed_m_s
        if v * self._ramp(v) > length_m:  # it never reaches the speed: find the peak
            lo, hi = 0.0, v
            for _ in range(60):
                mid = (lo + hi) / 2
                if mid * self._ramp(mid) > length_m:
                    hi = mid
                else:
                    lo = mid
            v = lo
        ramp = self._ramp(v)
        cruise = (length_m - v * ramp) / v
        return Profile(
            length_m, v, 2 * ramp + max(cruise, 0.0), ramp, self.jerk, self.accel, 0.0, self.jerk_time_s
        )

    def changed(self, p: Profile, speed_m_s: float) -> Profile:
        """Leg ``p``, built at its peak speed and under way in its acceleration (the next leg
        of a fast waypoint, when the waypoint is reached), given DO_CHANGE_SPEED
        ``speed_m_s``, as ArduPilot's SCurve::set_speed_max re-plans it: the change goes into
        its cruise after the acceleration, a decrease only when that cruise lasts more than 12
        jerk times, an increase only up to cruise length / (12 jerk times), within half the
        cruise and still stopping at the end; otherwise the leg keeps its speed (SITL, the
        demo's drone 3: 6 -> 1.5 m/s on a 45 m leg kept 6; 0.3 -> 0.6 on 3.9 m was taken)."""
        v1 = p.peak_m_s
        dv = speed_m_s - v1
        if p.length_m <= 0 or v1 <= 0 or speed_m_s <= 0 or abs(dv) < 1e-9 or p.first_m_s > 0:
            return p
        tj = self.jerk_time_s  # SCurve's jerk time for this change: cbrt(dv pi / (4 snap)), at most tj
        window = 12 * min((abs(dv) * tj / (2 * self.jerk)) ** (1 / 3), tj)
        cruise_m = v1 * max(p.duration_s - 2 * p.braking_s, 0.0)
        if dv < 0 and window >= cruise_m / v1:
            return p
        target = speed_m_s if dv < 0 else min(speed_m_s, cruise_m / window)
        if target <= v1 and dv > 0:
            return p
        up = v1 * self._ramp(v1) / 2

        def fits(v2: float) -> bool:
            change = (v1 + v2) / 2 * self._ramp(v2 - v1)
            return change <= cruise_m / 2 and up + change + v2 * self._ramp(v2) / 2 <= p.length_m

        v2 = target
        if not fits(v2):
            lo, hi = v1, target  # lo fits (no change), hi does not
            for _ in range(40):
                mid = (lo + hi) / 2
                lo, hi = (mid, hi) if fits(mid) else (lo, mid)
            v2 = lo
        if abs(v2 - v1) < 1e-6:
            return p
        change = (v1 + v2) / 2 * self._ramp(v2 - v1)
        down = v2 * self._ramp(v2) / 2
        cruise = (p.length_m - up - change - down) / v2
        duration = self._ramp(v1) + self._ramp(v2 - v1) + max(cruise, 0.0) + self._ramp(v2)
        return Profile(p.length_m, v2, duration, self._ramp(v2), self.jerk, self.accel, v1, self.jerk_time_s)

    def flown(
        self,
        length_m: float,
        speed_m_s: float,
        prev: Profile | None,
        turn_rad: float,
        base_m_s: float | None,
        radius_m: float = 2.0,
    ) -> tuple[Profile, float]:
        """The leg AUTO flies to a waypoint ``length_m`` on, with DO_CHANGE_SPEED ``speed_m_s``
        written before it, and its overlap with the leg before (`overlap_s`; ``prev`` None
        after a hold or the takeoff). A leg that overlaps was built at ``base_m_s`` (the speed
        in force when ``prev`` began) and takes the change as `changed` allows; one that does
        not starts from rest at ``speed_m_s``."""
        fresh = self.profile(length_m, speed_m_s)
        if prev is None or length_m <= 0:
            return fresh, 0.0
        built = self.profile(length_m, base_m_s) if base_m_s else fresh
        ov = self.overlap_s(prev, built, turn_rad, radius_m)
        if ov <= 0:
            return fresh, 0.0
        return self.changed(built, speed_m_s), ov

    def overlap_s(self, prev: Profile, nxt: Profile, turn_rad: float, radius_m: float = 2.0) -> float:
        """Seconds the next leg's S-curve runs alongside the end of the previous one at a fast
        waypoint: the longest overlap, up to the previous leg's braking, whose corner (the two
        targets added, half way through) stays within ``radius_m`` of the point, as SCurve's
        turn-in waits for it; ``turn_rad``: the change of direction there."""

        def cut(ov: float) -> float:
            short = prev.length_m - prev.at(prev.duration_s - ov / 2)[0]
            ahead = nxt.at(ov / 2)[0]
            return math.sqrt(max(short * short + ahead * ahead - 2 * short * ahead * math.cos(turn_rad), 0.0))

        top = min(prev.braking_s, nxt.duration_s)
        if top <= 0:
            return 0.0
        if cut(top) <= radius_m:
            return top
        lo, hi = 0.0, top  # the cut grows with the overlap
        for _ in range(30):
            mid = (lo + hi) / 2
            if cut(mid) <= radius_m:
                lo = mid
            else:
                hi = mid
        return lo

    def interval(
        self, length_m: float, speed_m_s: float, prev_braking_s: float, hold_s: float = 0.0
    ) -> tuple[float, float]:
        """Seconds from reaching the previous waypoint to reaching this one (its hold
        included), and this leg's braking time; ``prev_braking_s`` is the previous leg's when
        it ended at a waypoint without a hold whose corner allows it (`overlap_s`; else 0)."""
        p = self.profile(length_m, speed_m_s)
        return max(p.duration_s - prev_braking_s, 0.0) + hold_s, p.braking_s


ARDUCOPTER = WaypointModel()  # WPNAV_ACCEL 250 cm/s^2, WPNAV_JERK 1 m/s^3 (4.7 defaults)
