"""The vehicle's geofence: polygon inclusion fences from the fence mission (mission_type 1), the
altitude and circle (FENCE_RADIUS around home) fences, and the breach distance that decides
RTL versus Copter's give-up LAND.

A mixin of sim.vehicle.Vehicle (reads params, position, home; not used on its own). The breach
*action* is a failsafe and stays with the other failsafes in the vehicle.
"""

from __future__ import annotations

import math

from sim.consts import M
from sim.mission_proto import Item

FENCE_GIVE_UP_M = 100.0  # AC_FENCE_GIVE_UP_DISTANCE
AVOID_FRAC = 0.25  # AC_Avoid's stopping curve, a fraction of WPNAV_ACCEL (fitted: SITL stopped at
# 58.2 m on a 60 m circle with FENCE_MARGIN 2)




def inside(n: float, e: float, poly: list[tuple[float, float]]) -> bool:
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


class FenceMixin:
    """Fence geometry and breach checks of a Vehicle."""

    def _parse_fence(self, items: list[Item]) -> list[list[tuple[float, float]]]:
        polys: list[list[tuple[float, float]]] = []
        cur: list[tuple[float, float]] = []
        want = 0
        for it in items:
            if it.command != M.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION:
                continue
            if not cur:
                want = int(it.param1)
            n, e, _ = self.ned_of(it.x / 1e7, it.y / 1e7, 0.0)
            cur.append((n, e))
            if len(cur) >= want:
                if len(cur) >= 3:
                    polys.append(cur)
                cur = []
        return polys

    def _fence_enabled(self) -> bool:
        return self.params.values.get("FENCE_ENABLE", 0) >= 1

    def _fence_breach_reason(self) -> str:
        p = self.params.values
        ftype = int(p["FENCE_TYPE"])
        if ftype & 1 and self.alt > p["FENCE_ALT_MAX"]:
            return "altitude"
        hn, he, _hd = self.home_ned
        if ftype & 2 and (self.n - hn) ** 2 + (self.e - he) ** 2 > p["FENCE_RADIUS"] ** 2:
            return "circle"
        if ftype & 4 and self.fence_polys and not any(
                inside(self.n, self.e, poly) for poly in self.fence_polys):
            return "polygon"
        return ""

    def _fence_breach_distance(self) -> float:
        """How far outside the altitude and circle fences (AC_Fence::get_breach_distance; the
        polygon does not count), metres."""
        p = self.params.values
        ftype = int(p["FENCE_TYPE"])
        out = 0.0
        if ftype & 1:
            out = max(out, self.alt - p["FENCE_ALT_MAX"])
        if ftype & 2:
            out = max(out, math.hypot(self.n - self.home_ned[0], self.e - self.home_ned[1])
                      - p["FENCE_RADIUS"])
        return out

    def _fence_allows(self, pos: tuple[float, float, float]) -> bool:
        """AC_Fence::check_destination_within_fence: may a GUIDED target (NED) be flown to?"""
        p = self.params.values
        ftype = int(p["FENCE_TYPE"])
        n, e, d = pos
        if ftype & 1 and self.home_ned[2] - d > p["FENCE_ALT_MAX"]:
            return False
        hn, he, _hd = self.home_ned
        if ftype & 2 and math.hypot(n - hn, e - he) > p["FENCE_RADIUS"]:
            return False
        return not (ftype & 4 and self.fence_polys and
                    not any(inside(n, e, poly) for poly in self.fence_polys))

    def _fence_avoid(self, vn: float, ve: float, vd: float, acc: float):
        """AC_Avoid on a velocity command: the speed toward each fence is limited so that the
        copter stops FENCE_MARGIN inside it (SITL: stopped at 58 m of a 60 m circle)."""
        from sim.physics import KP, sqrt_controller

        p = self.params.values
        ftype = int(p["FENCE_TYPE"])
        margin = self.params.used["FENCE_MARGIN"]
        walls: list[tuple[float, float, float]] = []  # (outward unit n, e, distance to go)
        if ftype & 2:
            hn, he, _hd = self.home_ned
            rn, re_ = self.n - hn, self.e - he
            r = math.hypot(rn, re_)
            if r > 1e-6:
                walls.append((rn / r, re_ / r, p["FENCE_RADIUS"] - margin - r))
        if ftype & 4:
            for poly in self.fence_polys:
                if inside(self.n, self.e, poly):
                    walls.extend(_edges_near(self.n, self.e, poly, margin))
        for un, ue, togo in walls:
            out = vn * un + ve * ue
            lim = sqrt_controller(max(togo, 0.0), KP, AVOID_FRAC * acc)
            if out > lim:
                vn, ve = vn - (out - lim) * un, ve - (out - lim) * ue
        if ftype & 1:
            climb_lim = sqrt_controller(max(p["FENCE_ALT_MAX"] - margin - self.alt_above_home,
                                            0.0), KP, AVOID_FRAC * acc)
            vd = max(vd, -climb_lim)
        return vn, ve, vd


def _edges_near(n: float, e: float, poly: list[tuple[float, float]], margin: float):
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
