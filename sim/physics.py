"""The airframe: a point mass that follows a wanted velocity within ArduCopter's acceleration and
jerk limits (fitted to ArduCopter 4.7 SITL), with constant wind capped by the airspeed limit.

Owns the kinematic state (NED position, velocity, acceleration, heading); the wanted velocity
comes from the Navigator (sim/navigator.py).
"""

from __future__ import annotations

import math

from cropduster_sim.consts import clamp as _clamp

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
YAW_RATE = math.radians(60.0)  # ATC_SLEW_YAW 6000 cdeg/s: the heading slews at 60 deg/s


def sqrt_controller(err: float, p: float, acc: float) -> float:
    """AC_PosControl's sqrt_controller: linear (gain p) near zero, sqrt(2 a d) further out."""
    lin = acc / (p * p)
    if err > lin:
        return math.sqrt(2.0 * acc * (err - 0.5 * lin))
    return p * err


def approach(dn: float, de: float, vmax: float, acc: float) -> tuple[float, float]:
    """Desired horizontal velocity toward an offset: sqrt controller, speed limit."""
    dist = math.hypot(dn, de)
    if dist < 1e-6:
        return 0.0, 0.0
    speed = min(vmax, sqrt_controller(dist, KP, BRAKE_FRAC * acc))
    return dn / dist * speed, de / dist * speed


def approach1(dd: float, down_max: float, up_max: float) -> float:
    """Desired vertical (down-positive) velocity toward a down offset."""
    speed = min(sqrt_controller(abs(dd), KP_Z, BRAKE_Z), down_max if dd > 0 else up_max)
    return math.copysign(speed, dd)


def turn(yaw: float, target: float, step: float) -> float:
    """``yaw`` moved toward ``target`` by at most ``step`` radians, the short way round."""
    diff = (target - yaw + math.pi) % (2.0 * math.pi) - math.pi
    return target if abs(diff) <= step else yaw + math.copysign(step, diff)


class Body:
    """Kinematic state of one copter: NED metres from the EKF origin, m/s, m/s^2, heading rad."""

    __slots__ = ("n", "e", "d", "vn", "ve", "vd", "an", "ae", "ad", "yaw")

    def __init__(self, yaw: float = 0.0) -> None:
        self.n = self.e = self.d = 0.0
        self.vn = self.ve = self.vd = 0.0
        self.an = self.ae = self.ad = 0.0  # acceleration (the controller's jerk limit)
        self.yaw = yaw

    @property
    def position(self) -> tuple[float, float, float]:
        return self.n, self.e, self.d

    @property
    def ground_speed(self) -> float:
        return math.hypot(self.vn, self.ve)

    def stop(self) -> None:
        """On the ground: no motion."""
        self.vn = self.ve = self.vd = 0.0
        self.an = self.ae = self.ad = 0.0

    def fly(
        self,
        want_n: float,
        want_e: float,
        want_d: float,
        dt: float,
        acc: float,
        wind: tuple[float, float],
        airspeed_max: float,
        falling: bool,
    ) -> bool:
        """One step toward the wanted ground velocity; True when it touches the ground (d >= 0
        while descending). ``wind`` (N, E m/s) is rejected up to ``airspeed_max`` air-relative
        (full tilt), so only a strong headwind slows it; ``falling``: motors off, no control."""
        wn, we = wind
        if wn or we:
            an, ae = want_n - wn, want_e - we
            air = math.hypot(an, ae)
            if air > airspeed_max:
                want_n, want_e = an * airspeed_max / air + wn, ae * airspeed_max / air + we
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
        if falling:
            self.vd = want_d
        self.n += self.vn * dt
        self.e += self.ve * dt
        self.d += self.vd * dt
        if self.d >= 0.0 and self.vd >= 0.0:
            self.d = 0.0
            return True
        return False
