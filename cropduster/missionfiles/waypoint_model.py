"""How ArduCopter 4.7 flies AUTO waypoints, as measured on SITL (docs/autopilot-notes.md
#auto-waypoint-timing): each leg is a jerk-limited (S-curve) move from rest to rest at the
leg's speed, WPNAV_ACCEL and WPNAV_JERK; a waypoint counts as reached when the S-curve target
arrives at it (the copter is then ~0.05 m from it, no WPNAV_RADIUS early acceptance); after a
waypoint without a hold the next leg starts as this one starts braking (AC_WPNav's fast
waypoints), so only one deceleration is saved per corner.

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
        if t <= 0 or self.length_m <= 0:
            return 0.0, 0.0
        if t >= self.duration_s:
            return self.length_m, 0.0
        s = v = a = 0.0
        for d, j in self._phases():
            h = min(d, t)
            s += v * h + a * h * h / 2 + j * h ** 3 / 6
            v += a * h + j * h * h / 2
            a += j * h
            t -= h
            if t <= 0:
                break
        return min(s, self.length_m), max(v, 0.0)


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

    def interval(self, length_m: float, speed_m_s: float, prev_braking_s: float,
                 hold_s: float = 0.0) -> tuple[float, float]:
        """Seconds from reaching the previous waypoint to reaching this one (its hold
        included), and this leg's braking time; ``prev_braking_s`` is the previous leg's when
        it ended at a waypoint without a hold (0 otherwise)."""
        p = self.profile(length_m, speed_m_s)
        return max(p.duration_s - prev_braking_s, 0.0) + hold_s, p.braking_s


ARDUCOPTER = WaypointModel()  # WPNAV_ACCEL 250 cm/s^2, WPNAV_JERK 1 m/s^3 (4.7 defaults)
