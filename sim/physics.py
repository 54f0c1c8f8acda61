"""The vehicle's flight model: a point mass with ArduCopter's speed, acceleration and climb
limits (WPNAV_*), sqrt braking, LAND/RTL descent, constant wind with an airspeed cap, touchdown.

A mixin of sim.vehicle.Vehicle (integrates its state; not used on its own).
"""

from __future__ import annotations

import math

from sim.consts import ALT_HOLD, AUTO, GUIDED, LAND, RTL, STABILIZE, M
from sim.consts import clamp as _clamp
from sim.params import at_use

GUIDED_VEL_TIMEOUT_S = 3.0
PHYSICS_DT = 0.05
MAX_DT = 0.25  # the coarsest physics step, after a stall
KP = 1.0  # position loop gain, 1/s
VERT_ACC = 5.0  # m/s^2


def _approach(dn: float, de: float, vmax: float, acc: float) -> tuple[float, float]:
    """Desired horizontal velocity toward an offset: P gain, sqrt braking curve, speed limit."""
    dist = math.hypot(dn, de)
    if dist < 1e-6:
        return 0.0, 0.0
    speed = min(vmax, KP * dist, math.sqrt(2.0 * acc * dist))
    return dn / dist * speed, de / dist * speed


def _approach1(dd: float, down_max: float, up_max: float, acc: float) -> float:
    """Desired vertical (down-positive) velocity toward a down offset."""
    mag = abs(dd)
    speed = min(KP * mag, math.sqrt(2.0 * acc * mag), down_max if dd > 0 else up_max)
    return math.copysign(speed, dd)


class PhysicsMixin:
    """Point-mass flight of a Vehicle."""

    def _speed_limit(self) -> float:
        if self.speed_override is not None:
            return self.speed_override
        p = self.params.values
        if self.mode == RTL and at_use(p, "RTL_SPEED") > 0:
            return max(at_use(p, "RTL_SPEED"), 20.0) / 100
        return at_use(p, "WPNAV_SPEED") / 100

    def _step(self, dt: float) -> None:
        """One physics step: the mode's target, a point-mass with speed/accel/climb limits."""
        p = self.params.values  # plain dict: hot path
        if self.mode == GUIDED and self.tgt_vel is not None and \
                self.t - self.tgt_vel_t > GUIDED_VEL_TIMEOUT_S:
            self.tgt_vel = None  # ArduPilot stops after 3 s without a velocity command
            self.tgt = (self.n, self.e, self.d)
        if self.tgt_ff is not None and self.t - self.tgt_vel_t > GUIDED_VEL_TIMEOUT_S:
            self.tgt_ff = None  # a stale feed-forward is dropped too
        if self.mode == AUTO:
            self._auto_step()
        up_max = at_use(p, "WPNAV_SPEED_UP") / 100  # stored as sent, constrained here
        dn_max = at_use(p, "WPNAV_SPEED_DN") / 100
        acc = at_use(p, "WPNAV_ACCEL") / 100
        vmax = self._speed_limit()
        want_n = want_e = want_d = 0.0
        landing = self.mode == LAND or (self.mode == RTL and self.rtl_stage == "land") or (
            self.mode == AUTO and self.auto_item is not None and self.rtl_stage == "land"
            and self.auto_item.command in (M.MAV_CMD_NAV_LAND, M.MAV_CMD_NAV_RETURN_TO_LAUNCH))
        if self.landed or not self.armed:
            if not self.armed and not self.landed:  # forced disarm in the air: fall
                want_d = 10.0
                self.vd = 10.0
            else:
                self.vn = self.ve = self.vd = 0.0
                self.d = max(self.d, 0.0) if self.landed else self.d
                if self.armed and self.mode in (LAND, RTL):
                    self.disarm(why="landed")
                self._battery(dt)
                self._sprayer(dt)
                return
        else:
            if self.mode in (RTL,) or (self.mode == AUTO and self.auto_item is not None and
                                       self.auto_item.command in (M.MAV_CMD_NAV_RETURN_TO_LAUNCH,
                                                                  M.MAV_CMD_NAV_LAND)):
                self._rtl_targets()
            tn, te, td = self.tgt
            if landing:
                tn, te = self.tgt[0], self.tgt[1]
                high = self.alt > p["LAND_ALT_LOW"] / 100
                vdesc = dn_max if high else at_use(p, "LAND_SPEED") / 100
                want_d = vdesc
                want_n, want_e = _approach(tn - self.n, te - self.e, vmax, acc)
            elif self.mode == GUIDED and self.tgt_vel is not None:
                want_n, want_e, want_d = self.tgt_vel
                h = math.hypot(want_n, want_e)
                if h > vmax:
                    want_n, want_e = want_n * vmax / h, want_e * vmax / h
            elif self.mode == STABILIZE or self.mode == ALT_HOLD:
                want_n, want_e = at_use(p, "SIM_WIND_N"), at_use(p, "SIM_WIND_E")  # no hold: drift
                want_d = _approach1(td - self.d, dn_max, up_max, acc)
            else:
                want_n, want_e = _approach(tn - self.n, te - self.e, vmax, acc)
                want_d = _approach1(td - self.d, dn_max, up_max, acc)
                ff = self.tgt_ff
                if ff is not None and self.mode == GUIDED:  # pos + vel: vel is a feed-forward
                    want_n, want_e, want_d = want_n + ff[0], want_e + ff[1], want_d + ff[2]
                    h = math.hypot(want_n, want_e)
                    if h > vmax:
                        want_n, want_e = want_n * vmax / h, want_e * vmax / h
            want_d = _clamp(want_d, -up_max, dn_max if not landing else max(dn_max, want_d))
        # wind: the air-relative velocity is capped (full tilt), so a headwind slows the ground
        wn, we = at_use(p, "SIM_WIND_N"), at_use(p, "SIM_WIND_E")
        if (wn or we) and self.armed and self.mode not in (STABILIZE, ALT_HOLD):
            an, ae = want_n - wn, want_e - we
            air, amax = math.hypot(an, ae), at_use(p, "SIM_AIRSPEED_MAX")
            if air > amax:
                want_n, want_e = an * amax / air + wn, ae * amax / air + we
        # acceleration-limited velocity change
        dvn, dve = want_n - self.vn, want_e - self.ve
        dv = math.hypot(dvn, dve)
        lim = acc * dt
        if dv > lim:
            dvn, dve = dvn * lim / dv, dve * lim / dv
        self.vn += dvn
        self.ve += dve
        self.vd += _clamp(want_d - self.vd, -VERT_ACC * dt, VERT_ACC * dt)
        self.n += self.vn * dt
        self.e += self.ve * dt
        self.d += self.vd * dt
        if self.d >= 0.0 and self.vd >= 0.0:
            self.d = 0.0
            self._touchdown()
        self._battery(dt)
        self._sprayer(dt)

    def _rtl_targets(self) -> None:
        """RTL stages: climb to RTL_ALT, return over home, then land."""
        hn, he, _hd = self.home_ned
        rtl_alt = max(at_use(self.params.values, "RTL_ALT") / 100,
                      self.alt if self.rtl_stage == "climb" else 0)
        if self.mode == AUTO and self.auto_item is not None and \
                self.auto_item.command == M.MAV_CMD_NAV_LAND:
            if self.rtl_stage == "return" and math.hypot(self.tgt[0] - self.n,
                                                         self.tgt[1] - self.e) < 1.0:
                self.rtl_stage = "land"
            return
        if self.rtl_stage == "climb":
            self.tgt = (self.n, self.e, -rtl_alt)
            if self.alt >= rtl_alt - 0.3:
                self.rtl_stage = "return"
                self.tgt = (hn, he, self.d)
        elif self.rtl_stage == "return":
            self.tgt = (hn, he, self.tgt[2])
            if math.hypot(self.n - hn, self.e - he) < 1.0 and self.ground_speed < 0.5:
                self.rtl_stage = "land"
                self.tgt = (hn, he, self.d)

    def _touchdown(self) -> None:
        if self.landed:
            return
        self.landed = True
        self.ground_since = self.t
        self.vn = self.ve = self.vd = 0.0
        self.climb_to = None
        if self.mode in (LAND, RTL) or not self.armed:
            self.event("landed")
            self.disarm(force=True, why="landed")
        else:
            self.event("touchdown")
