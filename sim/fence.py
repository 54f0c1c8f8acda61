"""AC_Fence: the polygon inclusion fences of the fence mission (mission_type 1), the altitude and
circle (FENCE_RADIUS around home) fences, breach checks, the breach distance that decides RTL
versus Copter's give-up LAND, and AC_Avoid's slowing of a velocity command near a fence.

The breach *response* (FENCE_ACTION) is a failsafe and is the vehicle's (sim/failsafes.py).
"""

from __future__ import annotations

import math
from collections.abc import Iterable

from cropduster.geo import GeoOrigin
from cropduster_sim.consts import M
from cropduster_sim.mission_proto import MissionItemInt
from cropduster_sim.params import ParamTable
from cropduster_sim.physics import KP, sqrt_controller

FENCE_GIVE_UP_M = 100.0  # AC_FENCE_GIVE_UP_DISTANCE
AVOID_FRAC = 0.25  # AC_Avoid's stopping curve, a fraction of WPNAV_ACCEL (fitted: SITL stopped at
# 58.2 m on a 60 m circle with FENCE_MARGIN 2)
Vec3 = tuple[float, float, float]
Polygon = list[tuple[float, float]]


def inside(n: float, e: float, poly: Polygon) -> bool:
    """Point-in-polygon by ray casting (north/east metres)."""
    inside = False
    j = len(poly) - 1
    for i in range(len(poly)):
        ni, ei = poly[i]
        nj, ej = poly[j]
        if (ei > e) != (ej > e) and n < (nj - ni) * (e - ei) / (ej - ei + 1e-300) + ni:
            inside = not inside
        j = i
    return inside


class Fence:
    """FENCE_* in ``params``; polygons (NED metres from ``origin``, the EKF origin) from the
    fence mission; positions are NED from the EKF origin, the circle is centred on home."""

    def __init__(self, params: ParamTable, origin: GeoOrigin) -> None:
        self.params = params
        self.origin = origin
        self.home_ned: Vec3 = (0.0, 0.0, 0.0)
        self.polygons: list[Polygon] = []

    def load(self, items: Iterable[MissionItemInt]) -> None:
        """The inclusion polygons of a fence mission (vertex items; param1 = vertex count)."""
        polys: list[Polygon] = []
        cur: Polygon = []
        want = 0
        o = self.origin
        for it in items:
            if it.command != M.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION:
                continue
            if not cur:
                want = int(it.param1)
            e, n, _u = o.to_enu(it.x / 1e7, it.y / 1e7, o.alt_m)
            cur.append((n, e))
            if len(cur) >= want:
                if len(cur) >= 3:
                    polys.append(cur)
                cur = []
        self.polygons = polys

    def move_home(self, home_ned: Vec3) -> None:
        """DO_SET_HOME: the circle fence follows home."""
        self.home_ned = home_ned

    def enabled(self) -> bool:
        return self.params.values.get("FENCE_ENABLE", 0) >= 1

    def breach(self, position: Vec3) -> str:
        """Which fence ``position`` (NED) is outside: 'altitude', 'circle', 'polygon' or ''."""
        p = self.params.values
        n, e, d = position
        ftype = int(p["FENCE_TYPE"])
        if ftype & 1 and -d > p["FENCE_ALT_MAX"]:
            return "altitude"
        hn, he, _hd = self.home_ned
        if ftype & 2 and (n - hn) ** 2 + (e - he) ** 2 > p["FENCE_RADIUS"] ** 2:
            return "circle"
        if ftype & 4 and self.polygons and not any(inside(n, e, poly) for poly in self.polygons):
            return "polygon"
        return ""

    def breach_distance(self, position: Vec3) -> float:
        """How far outside the altitude and circle fences (AC_Fence::get_breach_distance; the
        polygon does not count), metres."""
        p = self.params.values
        n, e, d = position
        ftype = int(p["FENCE_TYPE"])
        out = 0.0
        if ftype & 1:
            out = max(out, -d - p["FENCE_ALT_MAX"])
        if ftype & 2:
            out = max(out, math.hypot(n - self.home_ned[0], e - self.home_ned[1]) - p["FENCE_RADIUS"])
        return out

    def allows(self, target: Vec3) -> bool:
        """AC_Fence::check_destination_within_fence: may a GUIDED target (NED) be flown to?"""
        p = self.params.values
        ftype = int(p["FENCE_TYPE"])
        n, e, d = target
        hn, he, hd = self.home_ned
        if ftype & 1 and hd - d > p["FENCE_ALT_MAX"]:
            return False
        if ftype & 2 and math.hypot(n - hn, e - he) > p["FENCE_RADIUS"]:
            return False
        return not (ftype & 4 and self.polygons and not any(inside(n, e, poly) for poly in self.polygons))

    def avoid(
        self, position: Vec3, vn: float, ve: float, vd: float, acc: float
    ) -> tuple[float, float, float]:
        """AC_Avoid on a velocity command: the speed toward each fence is limited so that the
        copter stops FENCE_MARGIN inside it (SITL: stopped at 58 m of a 60 m circle)."""
        p = self.params.values
        n, e, d = position
        ftype = int(p["FENCE_TYPE"])
        margin = self.params.used["FENCE_MARGIN"]
        walls: list[tuple[float, float, float]] = []  # (outward unit n, e, distance to go)
        if ftype & 2:
            hn, he, _hd = self.home_ned
            rn, re_ = n - hn, e - he
            r = math.hypot(rn, re_)
            if r > 1e-6:
                walls.append((rn / r, re_ / r, p["FENCE_RADIUS"] - margin - r))
        if ftype & 4:
            for poly in self.polygons:
                if inside(n, e, poly):
                    walls.extend(_edges_near(n, e, poly, margin))
        for un, ue, togo in walls:
            out = vn * un + ve * ue
            lim = sqrt_controller(max(togo, 0.0), KP, AVOID_FRAC * acc)
            if out > lim:
                vn, ve = vn - (out - lim) * un, ve - (out - lim) * ue
        if ftype & 1:
            above_home = self.home_ned[2] - d
            climb_lim = sqrt_controller(
                max(p["FENCE_ALT_MAX"] - margin - above_home, 0.0), KP, AVOID_FRAC * acc
            )
            vd = max(vd, -climb_lim)
        return vn, ve, vd


def _edges_near(n: float, e: float, poly: Polygon, margin: float):
    """(outward unit normal n, e, distance to go before the margin) of each polygon edge."""
    out = []
    m = len(poly)
    for i in range(m):
        (n1, e1), (n2, e2) = poly[i], poly[(i + 1) % m]
        dn, de = n2 - n1, e2 - e1
        length = math.hypot(dn, de)
        if length < 1e-9:
            continue
        t = max(0.0, min(1.0, ((n - n1) * dn + (e - e1) * de) / (length * length)))
        cn, ce = n1 + t * dn - n, e1 + t * de - e  # from the vehicle to the nearest point
        dist = math.hypot(cn, ce)
        if dist < 1e-9 or dist > 50.0 + margin:
            continue
        out.append((cn / dist, ce / dist, dist - margin))
    return out
