"""AUTO's waypoint legs as ArduCopter 4.7 flies them (docs/autopilot-notes.md#auto-waypoint-timing):
a position target moving along each leg by an S-curve (WPNAV_SPEED or DO_CHANGE_SPEED,
WPNAV_ACCEL, WPNAV_JERK). After a waypoint without a hold whose corner allows it
(`WaypointModel.overlap_s`), the next leg's S-curve starts as this one brakes, the two added,
and the waypoint is reached half way through; otherwise when the target arrives there.

The S-curve itself is `cropduster.missionfiles.waypoint_model` (the plan times its legs by the
same measured model); this module moves the target, the Navigator follows it."""

from __future__ import annotations

import math
from dataclasses import dataclass

from cropduster.missionfiles.waypoint_model import Profile, WaypointModel

Vec3 = tuple[float, float, float]


@dataclass
class Leg:
    """One straight leg from ``start`` to ``end`` (NED) and how long its target has moved."""

    start: Vec3
    end: Vec3
    profile: Profile
    elapsed: float = 0.0

    @classmethod
    def between(cls, start: Vec3, end: Vec3, speed_m_s: float, model: WaypointModel) -> Leg:
        length = math.hypot(end[0] - start[0], end[1] - start[1])
        return cls(start, end, model.profile(length, speed_m_s))

    def offset(self) -> tuple[float, float, float, float, float, float]:
        """Target offset from ``start``, its velocity and acceleration (north, east each)."""
        s, v, a = self.profile.state(self.elapsed)
        length = self.profile.length_m
        if length <= 0:
            return 0.0, 0.0, 0.0, 0.0, 0.0, 0.0
        un, ue = (self.end[0] - self.start[0]) / length, (self.end[1] - self.start[1]) / length
        return un * s, ue * s, un * v, ue * v, un * a, ue * a

    @property
    def finished(self) -> bool:
        return self.elapsed >= self.profile.duration_s


class LegPath:
    """The leg being flown, the one before it while it still brakes (``tail``) and the next
    one, whose S-curve starts ``overlap_s`` before this one ends (a fast waypoint)."""

    def __init__(self, leg: Leg, tail: Leg | None = None) -> None:
        self.leg = leg
        self.tail = tail
        self.next: Leg | None = None
        self.turn_in = math.inf  # this leg's elapsed time when the next one starts

    def set_next(self, nxt: Leg | None, overlap_s: float) -> None:
        """The next leg, run alongside this one for its last ``overlap_s`` (0: stop first)."""
        self.next = nxt if overlap_s > 0 else None
        self.turn_in = self.leg.profile.duration_s - overlap_s if self.next else math.inf

    def advance(self, dt: float) -> tuple[Vec3, Vec3, Vec3]:
        """Move the targets on by ``dt``: the position target (NED), its velocity and its
        acceleration."""
        self.leg.elapsed += dt
        if self.tail is not None:
            self.tail.elapsed += dt
            if self.tail.finished:
                self.tail = None
        if self.next is not None:
            self.next.elapsed = max(self.leg.elapsed - self.turn_in, 0.0)
        first = self.tail if self.tail is not None else self.leg
        n, e = first.start[0], first.start[1]
        vn = ve = an = ae = 0.0
        for leg in (self.tail, self.leg, self.next):
            if leg is not None:
                on, oe, ln, le, gn, ge = leg.offset()
                n, e, vn, ve, an, ae = n + on, e + oe, vn + ln, ve + le, an + gn, ae + ge
        return (n, e, self.leg.end[2]), (vn, ve, 0.0), (an, ae, 0.0)

    @property
    def reached(self) -> bool:
        """A fast waypoint is reached half way through the overlap (the next leg has run as
        long as this one has left: the copter is at the point); otherwise when this leg ends."""
        if self.next is not None:
            return (
                self.next.elapsed > 0 and self.next.elapsed >= self.leg.profile.duration_s - self.leg.elapsed
            )
        return self.leg.finished

    def promote(self, end: Vec3) -> LegPath | None:
        """The path of the next leg once this one is reached, if it goes to ``end``."""
        nxt = self.next
        if nxt is None or math.hypot(nxt.end[0] - end[0], nxt.end[1] - end[1]) > 1e-3:
            return None
        return LegPath(nxt, tail=self.leg)
