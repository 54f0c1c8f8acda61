"""The vehicle's flight model: a point mass with ArduCopter's speed, acceleration and climb
limits (WPNAV_*), sqrt braking, LAND/RTL descent, constant wind with an airspeed cap, touchdown.

A mixin of sim.vehicle.Vehicle (integrates its state; not used on its own).
"""

from __future__ import annotations

import math

from sim.consts import ALT_HOLD, AUTO, GUIDED, LAND, RTL, STABILIZE, M
from sim.consts import clamp as _clamp

GUIDED_VEL_TIMEOUT_S = 3.0
PHYSICS_DT = 0.05
MAX_DT = 0.25  # the coarsest physics step, after a stall
# The position controller, fitted to ArduCopter 4.7 SITL (copter.parm, --model +) traces of a
# 50 m GUIDED goto (8.46 m/s peak, 0.78 m overshoot, within 0.5 m after 9.4 s) and a 0 -> 5 m/s
# velocity step (1.46, 3.93, 4.73 m/s after 1, 2, 3 s): a sqrt controller (AC_PosControl's
# shape) on the position error gives the wanted velocity; a velocity P gain gives the wanted
# acceleration, limited to WPNAV_ACCEL, and the acceleration changes at a limited jerk.
KP = 0.79  # horizontal position gain, 1/s (the linear part of the sqrt controller)
BRAKE_FRAC = 0.49  # the sqrt controller's deceleration, as a fraction of WPNAV_ACCEL
KV = 1.16  # horizontal velocity gain, 1/s
JERK = 5.6  # horizontal jerk limit, m/s^3
KP_Z, BRAKE_Z, KV_Z, JERK_Z = 2.0, 0.5, 2.9, 16.0  # the same for the vertical axis
VERT_ACC = 0.77  # vertical acceleration limit, m/s^2
SPOOL_S = 3.0  # NAV_TAKEOFF accepted -> leaves the ground (SITL: 3.3 s of motor spool-up)
YAW_RATE = math.radians(60.0)  # ATC_SLEW_YAW 6000 cdeg/s: the heading slews at 60 deg/s
LAND_DETECT_S = 2.7  # touchdown -> disarm in LAND/RTL (SITL: 2.7 s, the land detector)


def sqrt_controller(err: float, p: float, acc: float) -> float:
    """AC_PosControl's sqrt_controller: linear (gain p) near zero, sqrt(2 a d) further out."""
    lin = acc / (p * p)
    if err > lin:
        return math.sqrt(2.0 * acc * (err - 0.5 * lin))
    return p * err


def _approach(dn: float, de: float, vmax: float, acc: float) -> tuple[float, float]:
    """Desired horizontal velocity toward an offset: sqrt controller, speed limit."""
    dist = math.hypot(dn, de)
    if dist < 1e-6:
        return 0.0, 0.0
    speed = min(vmax, sqrt_controller(dist, KP, BRAKE_FRAC * acc))
    return dn / dist * speed, de / dist * speed


def _approach1(dd: float, down_max: float, up_max: float) -> float:
    """Desired vertical (down-positive) velocity toward a down offset."""
    speed = min(sqrt_controller(abs(dd), KP_Z, BRAKE_Z), down_max if dd > 0 else up_max)
    return math.copysign(speed, dd)


def _turn(yaw: float, target: float, step: float) -> float:
    """``yaw`` moved toward ``target`` by at most ``step`` radians, the short way round."""
    diff = (target - yaw + math.pi) % (2.0 * math.pi) - math.pi
    return target if abs(diff) <= step else yaw + math.copysign(step, diff)


class PhysicsMixin:
    """Point-mass flight of a Vehicle."""

    def _speed_limit(self) -> float:
        if self.speed_override is not None:
            return self.speed_override
        u = self.params.used
        if self.mode == RTL and u["RTL_SPEED"] > 0:
            return max(u["RTL_SPEED"], 20.0) / 100
        return u["WPNAV_SPEED"] / 100

    def _step(self, dt: float) -> None:
        """One physics step: the mode's target, then the controller (sqrt-shaped velocity,
        acceleration limited by WPNAV_ACCEL and a jerk limit), wind, touchdown, yaw."""
        p = self.params.values  # plain dicts: hot path
        u = self.params.used  # the values as used (stored as sent, constrained: AT_USE)
        if self.mode == GUIDED and self.t - self.tgt_vel_t > u["GUID_TIMEOUT"]:
            if self.tgt_vel is not None and self.tgt_vel != (0.0, 0.0, 0.0):
                self.tgt_vel = (0.0, 0.0, 0.0)  # velocity timeout: brake, hold where it stops
            self.tgt_ff = None  # pos+vel: the target stops advancing (it coasted till now)
        if self.mode == AUTO:
            self._auto_step()
        up_max = u["WPNAV_SPEED_UP"] / 100
        dn_max = u["WPNAV_SPEED_DN"] / 100
        acc = u["WPNAV_ACCEL"] / 100
        vmax = self._speed_limit()
        want_n = want_e = want_d = 0.0
        landing = self.mode == LAND or (self.mode == RTL and self.rtl_stage == "land") or (
            self.mode == AUTO and self.auto_item is not None and self.rtl_stage == "land"
            and self.auto_item.command in (M.MAV_CMD_NAV_LAND, M.MAV_CMD_NAV_RETURN_TO_LAUNCH))
        if self.landed and self.armed and self.climb_to is not None and \
                self.t >= self.liftoff_t:
            self.landed = False  # motors spooled up: the takeoff climb begins
        if self.landed or not self.armed:
            if not self.armed and not self.landed:  # forced disarm in the air: fall
                want_d = 10.0
                self.vd = 10.0
            else:
                self.vn = self.ve = self.vd = 0.0
                self.an = self.ae = self.ad = 0.0
                self.d = max(self.d, 0.0) if self.landed else self.d
                if self.armed and self.mode in (LAND, RTL) and \
                        self.t - self.ground_since >= LAND_DETECT_S:
                    self.event("landed")
                    self.disarm(why="landed")
                self._battery(dt)
                self._sprayer(dt)
                return
        else:
            if self.mode in (RTL,) or (self.mode == AUTO and self.auto_item is not None and
                                       self.auto_item.command in (M.MAV_CMD_NAV_RETURN_TO_LAUNCH,
                                                                  M.MAV_CMD_NAV_LAND)):
                self._rtl_targets()
            ff = self.tgt_ff
            if ff is not None and self.mode == GUIDED:  # pos + vel: the target moves with vel
                tn, te, td = self.tgt
                self.tgt = (tn + ff[0] * dt, te + ff[1] * dt, td + ff[2] * dt)
            tn, te, td = self.tgt
            if landing:
                high = self.alt > p["LAND_ALT_LOW"] / 100
                want_d = dn_max if high else u["LAND_SPEED"] / 100
                want_n, want_e = _approach(tn - self.n, te - self.e, vmax, acc)
            elif self.mode == GUIDED and self.tgt_vel is not None:
                want_n, want_e, want_d = self.tgt_vel
                h = math.hypot(want_n, want_e)
                if h > vmax:
                    want_n, want_e = want_n * vmax / h, want_e * vmax / h
                if self._fence_enabled():  # AC_Avoid: stop short of the fence
                    want_n, want_e, want_d = self._fence_avoid(want_n, want_e, want_d, acc)
            elif self.mode == STABILIZE or self.mode == ALT_HOLD:
                want_n, want_e = u["SIM_WIND_N"], u["SIM_WIND_E"]  # drift
                want_d = _approach1(td - self.d, dn_max, up_max)
            else:
                want_n, want_e = _approach(tn - self.n, te - self.e, vmax, acc)
                want_d = _approach1(td - self.d, dn_max, up_max)
                if ff is not None and self.mode == GUIDED:  # the velocity is a feed-forward
                    want_n, want_e, want_d = want_n + ff[0], want_e + ff[1], want_d + ff[2]
                    h = math.hypot(want_n, want_e)
                    if h > vmax:
                        want_n, want_e = want_n * vmax / h, want_e * vmax / h
            want_d = _clamp(want_d, -up_max, dn_max if not landing else max(dn_max, want_d))
        # wind: the air-relative velocity is capped (full tilt), so a headwind slows the ground
        wn, we = u["SIM_WIND_N"], u["SIM_WIND_E"]
        if (wn or we) and self.armed and self.mode not in (STABILIZE, ALT_HOLD):
            an, ae = want_n - wn, want_e - we
            air, amax = math.hypot(an, ae), u["SIM_AIRSPEED_MAX"]
            if air > amax:
                want_n, want_e = an * amax / air + wn, ae * amax / air + we
        # velocity error -> acceleration (<= WPNAV_ACCEL), which changes at a limited jerk
        kv = min(KV, 1.0 / dt)
        dan, dae = kv * (want_n - self.vn), kv * (want_e - self.ve)
        a = math.hypot(dan, dae)
        if a > acc:
            dan, dae = dan * acc / a, dae * acc / a
        dan, dae = dan - self.an, dae - self.ae
        da, lim = math.hypot(dan, dae), JERK * dt
        if da > lim:
            dan, dae = dan * lim / da, dae * lim / da
        self.an += dan
        self.ae += dae
        kvz = min(KV_Z, 1.0 / dt)
        adz = _clamp(kvz * (want_d - self.vd), -VERT_ACC, VERT_ACC)
        self.ad += _clamp(adz - self.ad, -JERK_Z * dt, JERK_Z * dt)
        self.vn += self.an * dt
        self.ve += self.ae * dt
        self.vd += self.ad * dt
        if not self.armed:  # falling
            self.vd = want_d
        self.n += self.vn * dt
        self.e += self.ve * dt
        self.d += self.vd * dt
        if self.d >= 0.0 and self.vd >= 0.0:
            self.d = 0.0
            self._touchdown()
        self._yaw_step(dt)
        self._battery(dt)
        self._sprayer(dt)

    def _yaw_step(self, dt: float) -> None:
        """WP_YAW_BEHAVIOR 2: GUIDED and AUTO face where they fly (the target's bearing, or
        the commanded velocity's direction), RTL and LAND keep their heading; an explicit yaw
        in the setpoint wins. The heading slews at ATC_SLEW_YAW."""
        target = self.yaw_target
        if target is None and self.mode in (GUIDED, AUTO) and not self.landed:
            if self.tgt_vel is not None:
                vn, ve = self.tgt_vel[0], self.tgt_vel[1]
                if math.hypot(vn, ve) > 0.5:
                    target = math.atan2(ve, vn)
            elif self.yaw_track is not None:
                target = self.yaw_track
        if target is not None:
            self.yaw = _turn(self.yaw, target, YAW_RATE * dt)

    def _start_climb(self, alt: float) -> None:
        """A takeoff to ``alt`` m: the motors spool up for SPOOL_S, then the copter climbs."""
        self.climb_to = float(alt)
        self.tgt = (self.n, self.e, -float(alt))
        self.tgt_vel = None
        self.tgt_ff = None
        self.liftoff_t = self.t + self._spool_s

    _spool_s = SPOOL_S

    def _rtl_targets(self) -> None:
        """RTL stages: climb to RTL_ALT, return over home, loiter RTL_LOIT_TIME, then land."""
        hn, he, _hd = self.home_ned
        rtl_alt = max(self.params.used["RTL_ALT"] / 100,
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
                self.rtl_stage = "loiter"  # RTL_LOIT_TIME over home, then descend
                self.rtl_loiter_until = self.t + max(self.params.values["RTL_LOIT_TIME"], 0) / 1e3
        elif self.rtl_stage == "loiter":
            self.tgt = (hn, he, self.tgt[2])
            if self.t >= self.rtl_loiter_until:
                self.rtl_stage = "land"
                self.tgt = (hn, he, self.d)

    def _touchdown(self) -> None:
        if self.landed:
            return
        self.landed = True
        self.ground_since = self.t
        self.vn = self.ve = self.vd = 0.0
        self.climb_to = None
        self.an = self.ae = self.ad = 0.0
        if not self.armed:
            self.event("landed")
        else:  # in LAND/RTL the land detector disarms LAND_DETECT_S later (see _step)
            self.event("touchdown")
