"""AUTO's waypoint legs as ArduCopter 4.7 flies them (docs/autopilot-notes.md#auto-waypoint-timing):
a position target moving along each leg by an S-curve (WPNAV_SPEED or DO_CHANGE_SPEED,
WPNAV_ACCEL, WPNAV_JERK), the waypoint reached when the target arrives; after a waypoint
without a hold the next leg's target starts as this one starts braking (fast waypoints).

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

    def offset(self) -> tuple[float, float, float, float]:
        """Target offset from ``start`` (north, east) and its velocity (north, east)."""
        s, v = self.profile.at(self.elapsed)
        length = self.profile.length_m
        if length <= 0:
            return 0.0, 0.0, 0.0, 0.0
        un, ue = (self.end[0] - self.start[0]) / length, (self.end[1] - self.start[1]) / length
        return un * s, ue * s, un * v, ue * v

    @property
    def braking(self) -> bool:
        return self.elapsed >= self.profile.duration_s - self.profile.braking_s

    @property
    def finished(self) -> bool:
        return self.elapsed >= self.profile.duration_s


class LegPath:
    """The leg being flown and the next one (started while this one brakes, when allowed)."""

    def __init__(self, leg: Leg, nxt: Leg | None = None) -> None:
        self.leg = leg
        self.next = nxt

    def advance(self, dt: float) -> tuple[Vec3, Vec3]:
        """Move the targets on by ``dt``: the position target (NED) and its velocity."""
        if self.next is not None and self.leg.braking:
            self.next.elapsed += dt
        self.leg.elapsed += dt
        on, oe, vn, ve = self.leg.offset()
        n, e = self.leg.start[0] + on, self.leg.start[1] + oe
        if self.next is not None and self.next.elapsed > 0:
            on2, oe2, vn2, ve2 = self.next.offset()
            n, e, vn, ve = n + on2, e + oe2, vn + vn2, ve + ve2
        return (n, e, self.leg.end[2]), (vn, ve, 0.0)

    def promote(self, end: Vec3) -> LegPath | None:
        """The path of the next leg once this one is reached, if it goes to ``end``."""
        nxt = self.next
        if nxt is None or math.hypot(nxt.end[0] - end[0], nxt.end[1] - end[1]) > 1e-3:
            return None
        return LegPath(nxt)
