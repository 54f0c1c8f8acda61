"""The Navigator: the one owner of where the copter is told to go (position, velocity and climb
targets, heading target, RTL stages) and of the velocity it wants from them (AC_PosControl's
shape: sqrt controller on the position error, WPNAV_* limits, LAND/RTL descent).

Everything that moves a target — GUIDED setpoints, takeoff, mode changes, AUTO items, RTL —
calls a method here; the airframe (sim/physics.py) then follows the wanted velocity.
"""

from __future__ import annotations

import math

from cropduster_sim.consts import ALT_HOLD, AUTO, BRAKE, GUIDED, LAND, LOITER, RTL, STABILIZE, Mode
from cropduster_sim.consts import clamp as _clamp
from cropduster_sim.physics import KV, YAW_RATE, Body, approach, approach1, turn
from cropduster_sim.wp_legs import LegPath

Vec3 = tuple[float, float, float]
SPOOL_S = 3.0  # NAV_TAKEOFF accepted -> leaves the ground (SITL: 3.3 s of motor spool-up)
FACE_TARGET_M = 2.0  # a position target further than this turns the nose to it
ZERO: Vec3 = (0.0, 0.0, 0.0)
BRAKED_M_S = 0.5  # a hold mode brakes to this speed, then holds where it is (SITL: a 10 m/s
# GUIDED flight cut to LAND or BRAKE is below 1 m/s 3.8-4.0 s later, below 0.1 m/s 4.5-5.7 s)


class Navigator:
    """Position, velocity and climb targets of one copter (NED metres from the EKF origin)."""

    def __init__(self, t0: float = 0.0) -> None:
        self.tgt: Vec3 = ZERO  # position target
        self.tgt_vel: Vec3 | None = None  # velocity command (GUIDED)
        self.tgt_ff: Vec3 | None = None  # velocity feed-forward of a pos+vel setpoint
        self.tgt_vel_t = 0.0  # when the last velocity or pos+vel setpoint came
        self.climb_to: float | None = None  # takeoff target altitude (m, up)
        self.liftoff_t = t0  # when a takeoff's spool-up ends
        self.yaw_target: float | None = None  # an explicit yaw from a setpoint
        self.yaw_track: float | None = None  # bearing to the position target (face travel)
        self.speed_override: float | None = None  # DO_CHANGE_SPEED, m/s
        self.rtl_stage = ""  # "climb", "return", "loiter", "land"
        self.braking = False  # a hold mode entered at speed: brake, then hold there
        self.rtl_loiter_until = t0
        self.path: LegPath | None = None  # AUTO's S-curve waypoint legs (sim/wp_legs.py)

    # ------------------------------------------------------------------ targets
    def hold(self, here: Vec3) -> None:
        """Stay at ``here`` (a new position target, nothing else changed)."""
        self.tgt = here

    def enter_mode(self, mode: Mode, here: Vec3, speed_m_s: float = 0.0) -> None:
        """The targets a newly entered flight mode starts from (Copter::set_mode's inits). A
        hold mode entered at ``speed_m_s`` brakes first (at the acceleration limit) and holds
        where it stops, as AC_Loiter does; it does not fly back to where it was entered."""
        self.braking = False
        self.tgt_vel = None
        self.tgt_ff = None
        self.yaw_target = self.yaw_track = None
        self.speed_override = None
        self.path = None
        if mode == GUIDED:
            self.tgt = here
            if self.climb_to is not None:  # a takeoff in progress carries on
                self.tgt = (here[0], here[1], -self.climb_to)
        else:
            self.climb_to = None
        if mode in _HOLD_MODES:
            self.tgt = here
            self.braking = speed_m_s > BRAKED_M_S
        if mode == RTL:
            self.rtl_stage = "climb"
        elif mode == LAND:
            self.rtl_stage = "land"

    def takeoff(self, here: Vec3, alt: float, t: float, spool_s: float = SPOOL_S) -> None:
        """Climb straight up to ``alt`` m (above the origin) once the motors have spooled up."""
        self.climb_to = float(alt)
        self.tgt = (here[0], here[1], -float(alt))
        self.tgt_vel = None
        self.tgt_ff = None
        self.liftoff_t = t + spool_s

    def takeoff_done(self) -> None:
        self.climb_to = None

    def cancel_takeoff(self, here: Vec3) -> None:
        """A position target during spool-up: the copter stays where it is (on the ground)."""
        self.climb_to = None
        self.tgt = here

    def stop(self, here: Vec3, t: float) -> None:
        """ArduCopter's mode_guided.init(true): brake (at the controller's limits) and hold
        where the copter stops."""
        self.tgt = here
        self.tgt_vel = ZERO
        self.tgt_vel_t = t
        self.tgt_ff = None
        self.climb_to = None

    def go_to(
        self, pos: Vec3, here: Vec3, t: float, ff: Vec3 | None = None, yaw: float | None = None
    ) -> None:
        """A position target (with an optional velocity feed-forward that moves it on, and an
        explicit heading: None faces the travel). It replaces a takeoff's climb target."""
        self.climb_to = None
        self.yaw_target = yaw
        self.tgt = pos
        self.tgt_vel = None
        self.tgt_ff = ff
        self.tgt_vel_t = t
        dn, de = pos[0] - here[0], pos[1] - here[1]
        if math.hypot(dn, de) > FACE_TARGET_M:  # face the destination (WP_YAW_BEHAVIOR 2)
            self.yaw_track = math.atan2(de, dn)

    def fly_velocity(self, vel: Vec3, t: float, yaw: float | None = None) -> None:
        """A velocity command, kept until GUID_TIMEOUT without a new one."""
        self.yaw_target = yaw
        self.tgt_vel = vel
        self.tgt_ff = None
        self.tgt_vel_t = t
        self.yaw_track = None

    def reposition(self, pos: Vec3) -> None:
        """DO_REPOSITION: a new position target, any velocity command dropped."""
        self.tgt = pos
        self.tgt_vel = None

    def set_speed(self, speed_m_s: float) -> None:
        self.speed_override = speed_m_s

    def start_rtl(self) -> None:
        """AUTO's NAV_RETURN_TO_LAUNCH: RTL's stages at RTL's speed (AC_WPNav's init drops a
        mission's DO_CHANGE_SPEED: SITL returned at 10 m/s after 0.9 m/s legs)."""
        self.rtl_stage = "climb"
        self.speed_override = None
        self.path = None

    def land_at(self, n: float, e: float, here_d: float) -> None:
        """AUTO NAV_LAND: fly over (n, e) at the present height, then descend."""
        self.tgt = (n, e, here_d)
        self.rtl_stage = "return"

    def guided_timeout(self, t: float, timeout_s: float) -> None:
        """GUID_TIMEOUT without a setpoint: a velocity command brakes to a stop, a pos+vel
        target stops advancing (it coasted till now)."""
        if t - self.tgt_vel_t > timeout_s:
            if self.tgt_vel is not None and self.tgt_vel != ZERO:
                self.tgt_vel = ZERO
            self.tgt_ff = None

    # ------------------------------------------------------------------ RTL
    def rtl_step(
        self,
        b: Body,
        home_ned: Vec3,
        rtl_alt_m: float,
        loiter_s: float,
        ground_speed: float,
        t: float,
        auto_land: bool,
    ) -> None:
        """RTL stages: climb to RTL_ALT, return over home, loiter RTL_LOIT_TIME, then land.
        ``auto_land``: AUTO's NAV_LAND (fly over its point, then descend)."""
        alt = -b.d
        if auto_land:
            if self.rtl_stage == "return" and math.hypot(self.tgt[0] - b.n, self.tgt[1] - b.e) < 1.0:
                self.rtl_stage = "land"
            return
        hn, he, _hd = home_ned
        rtl_alt = max(rtl_alt_m, alt if self.rtl_stage == "climb" else 0)
        if self.rtl_stage == "climb":
            self.tgt = (b.n, b.e, -rtl_alt)
            if alt >= rtl_alt - 0.3:
                self.rtl_stage = "return"
                self.tgt = (hn, he, b.d)
        elif self.rtl_stage == "return":
            self.tgt = (hn, he, self.tgt[2])
            if math.hypot(b.n - hn, b.e - he) < 1.0 and ground_speed < 0.5:
                self.rtl_stage = "loiter"  # RTL_LOIT_TIME over home, then descend
                self.rtl_loiter_until = t + loiter_s
        elif self.rtl_stage == "loiter":
            self.tgt = (hn, he, self.tgt[2])
            if t >= self.rtl_loiter_until:
                self.rtl_stage = "land"
                self.tgt = (hn, he, b.d)

    # ------------------------------------------------------------------ control
    def speed_limit(self, mode: Mode, u: dict[str, float]) -> float:
        if self.speed_override is not None:
            return self.speed_override
        if mode == RTL and u["RTL_SPEED"] > 0:
            return max(u["RTL_SPEED"], 20.0) / 100
        return u["WPNAV_SPEED"] / 100

    def wanted_velocity(
        self, b: Body, mode: Mode, landing: bool, dt: float, u: dict[str, float], land_alt_low_m: float, avoid
    ) -> Vec3:
        """The velocity (NED m/s) the position controller wants now, in the air. ``avoid``:
        None, or AC_Avoid's limit on a velocity command (vn, ve, vd, acc) -> (vn, ve, vd)."""
        up_max = u["WPNAV_SPEED_UP"] / 100
        dn_max = u["WPNAV_SPEED_DN"] / 100
        acc = u["WPNAV_ACCEL"] / 100
        vmax = self.speed_limit(mode, u)
        ff = self.tgt_ff
        guided = mode == GUIDED
        if ff is not None and guided:  # pos + vel: the target moves with the velocity
            tn, te, td = self.tgt
            self.tgt = (tn + ff[0] * dt, te + ff[1] * dt, td + ff[2] * dt)
        if self.braking and math.hypot(b.vn, b.ve) < BRAKED_M_S:
            self.braking = False
            self.tgt = (b.n, b.e, self.tgt[2])
        tn, te, td = self.tgt
        if landing:
            want_d = dn_max if -b.d > land_alt_low_m else u["LAND_SPEED"] / 100
            want_n, want_e = approach(tn - b.n, te - b.e, vmax, acc)
            if self.braking:
                want_n = want_e = 0.0
        elif guided and self.tgt_vel is not None:
            want_n, want_e, want_d = self.tgt_vel
            h = math.hypot(want_n, want_e)
            if h > vmax:
                want_n, want_e = want_n * vmax / h, want_e * vmax / h
            if avoid is not None:  # AC_Avoid: stop short of the fence
                want_n, want_e, want_d = avoid(want_n, want_e, want_d, acc)
        elif mode == AUTO and self.path is not None:  # an S-curve leg: its target and velocity
            self.tgt, ff, fa = self.path.advance(dt)
            tn, te, td = self.tgt
            want_n, want_e = approach(tn - b.n, te - b.e, vmax, acc)
            # velocity and acceleration feed-forward (the airframe's velocity loop has gain KV)
            want_n, want_e = want_n + ff[0] + fa[0] / KV, want_e + ff[1] + fa[1] / KV
            h, cap = math.hypot(want_n, want_e), max(vmax, math.hypot(ff[0], ff[1]))
            if h > cap:
                want_n, want_e = want_n * cap / h, want_e * cap / h
            want_d = approach1(td - b.d, dn_max, up_max)
        elif mode == STABILIZE or mode == ALT_HOLD:
            want_n, want_e = u["SIM_WIND_N"], u["SIM_WIND_E"]  # drift
            want_d = approach1(td - b.d, dn_max, up_max)
        else:
            want_n, want_e = (0.0, 0.0) if self.braking else approach(tn - b.n, te - b.e, vmax, acc)
            want_d = approach1(td - b.d, dn_max, up_max)
            if ff is not None and guided:  # the velocity is a feed-forward
                want_n, want_e, want_d = want_n + ff[0], want_e + ff[1], want_d + ff[2]
                h = math.hypot(want_n, want_e)
                if h > vmax:
                    want_n, want_e = want_n * vmax / h, want_e * vmax / h
        want_d = _clamp(want_d, -up_max, dn_max if not landing else max(dn_max, want_d))
        return want_n, want_e, want_d

    def turn_step(self, b: Body, mode: Mode, landed: bool, dt: float) -> None:
        """WP_YAW_BEHAVIOR 2: GUIDED and AUTO face where they fly (the target's bearing, or
        the commanded velocity's direction), RTL and LAND keep their heading; an explicit yaw
        in the setpoint wins. The heading slews at ATC_SLEW_YAW."""
        target = self.yaw_target
        if target is None and (mode == GUIDED or mode == AUTO) and not landed:
            if self.tgt_vel is not None:
                vn, ve = self.tgt_vel[0], self.tgt_vel[1]
                if math.hypot(vn, ve) > 0.5:
                    target = math.atan2(ve, vn)
            elif self.yaw_track is not None:
                target = self.yaw_track
        if target is not None:
            b.yaw = turn(b.yaw, target, YAW_RATE * dt)


_HOLD_MODES = frozenset({LOITER, BRAKE, STABILIZE, ALT_HOLD, LAND})  # entered: hold here
