"""How ArduCopter 4.7 flies AUTO waypoints, as measured on SITL (docs/autopilot-notes.md
#auto-waypoint-timing): each leg is a jerk-limited (S-curve) move from rest to rest at the
leg's speed, WPNAV_ACCEL and WPNAV_JERK. After a waypoint without a hold the next leg's
S-curve starts while this one brakes, the two added (AC_WPNav's fast waypoints, SCurve's
turn-in), as early as its braking starts but no earlier than keeps the corner it cuts within
WPNAV_RADIUS of the waypoint; the waypoint is reached half way through that overlap (SITL:
0.1-0.3 m from it on the demo sortie's gentle turns, 1.54 m at a 124 degree corner; no
WPNAV_RADIUS early acceptance).

The plan schedules its legs with it (`cropduster.missionfiles.planning`) and the emulator's
AUTO flies its legs by it (sim/auto.py): measured on the demo field's drone-1 sortie, the
model's last waypoint came 5.8 s before SITL's 737.7 s."""

from __future__ import annotations

import math
from dataclasses import dataclass

__all__ = ["WaypointModel", "Profile", "ARDUCOPTER"]


@dataclass(frozen=True)
class Profile:
    """A rest-to-rest S-curve of one leg: its length (m), peak speed (m/s), duration and the
    duration of its braking (s); `at(t)` gives the distance and speed along it."""

    length_m: float
    peak_m_s: float
    duration_s: float
    braking_s: float
    jerk: float
    accel: float

    def _phases(self) -> list[tuple[float, float]]:
        """(duration, jerk) pieces: accelerate, cruise, brake."""
        v, j, a = self.peak_m_s, self.jerk, self.accel
        if v <= 0:
            return []
        if v * j <= a * a:
            tau = math.sqrt(v / j)
            up = [(tau, j), (tau, -j)]
        else:
            up = [(a / j, j), (v / a - a / j, 0.0), (a / j, -j)]
        cruise = self.duration_s - 2 * self.braking_s
        down = [(d, -jj) for d, jj in up]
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
    """ArduCopter's waypoint legs: WPNAV_ACCEL (m/s^2) and WPNAV_JERK (m/s^3)."""

    accel: float = 2.5
    jerk: float = 1.0

    def _ramp(self, v: float) -> float:
        """Seconds from rest to ``v`` (jerk-limited, then acceleration-limited)."""
        a, j = self.accel, self.jerk
        return 2 * math.sqrt(v / j) if v * j <= a * a else v / a + a / j

    def profile(self, length_m: float, speed_m_s: float) -> Profile:
        """The leg of ``length_m`` at most ``speed_m_s``: a lower peak when too short."""
        if length_m <= 0 or speed_m_s <= 0:
            return Profile(0.0, 0.0, 0.0, 0.0, self.jerk, self.accel)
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
        return Profile(length_m, v, 2 * ramp + max(cruise, 0.0), ramp, self.jerk, self.accel)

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
