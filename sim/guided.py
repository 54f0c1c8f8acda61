"""GUIDED setpoints as ArduCopter 4.x decodes them: SET_POSITION_TARGET_LOCAL_NED (frames 1/7/8/9)
and SET_POSITION_TARGET_GLOBAL_INT (frames 0/3/5/6/10/11), type_mask all-or-none for position
and velocity, and the stop-and-hold on invalid input (mode_guided.init(true)).

A mixin of sim.vehicle.Vehicle (sets its targets; not used on its own).
"""

from __future__ import annotations

import math

from sim.consts import GUIDED, M

POS_IGNORE, VEL_IGNORE = 0b111, 0b111000  # POSITION_TARGET_TYPEMASK x/y/z bits


class GuidedMixin:
    """Setpoint decoding and the GUIDED targets of a Vehicle."""

    def _h_set_position_target_local_ned(self, msg, ch) -> None:
        if not self._accepts_setpoints():
            self.stats.ignored["setpoint_not_guided"] += 1
            return
        f = msg.coordinate_frame
        if f not in (M.MAV_FRAME_LOCAL_NED, M.MAV_FRAME_LOCAL_OFFSET_NED, M.MAV_FRAME_BODY_NED,
                     M.MAV_FRAME_BODY_OFFSET_NED):
            self._guided_stop(f"setpoint_frame:{f}")  # ArduCopter: invalid input -> stop
            return
        x, y, vx, vy = msg.x, msg.y, msg.vx, msg.vy
        if f in (M.MAV_FRAME_BODY_NED, M.MAV_FRAME_BODY_OFFSET_NED):
            c, s = math.cos(self.yaw), math.sin(self.yaw)
            x, y = c * x - s * y, s * x + c * y
            vx, vy = c * vx - s * vy, s * vx + c * vy
        offset = f != M.MAV_FRAME_LOCAL_NED
        base = (self.n, self.e, self.d) if offset else (0.0, 0.0, 0.0)
        self._setpoint(msg.type_mask, (base[0] + x, base[1] + y, base[2] + msg.z),
                       (vx, vy, msg.vz), msg.yaw)

    def _h_set_position_target_global_int(self, msg, ch) -> None:
        if not self._accepts_setpoints():
            self.stats.ignored["setpoint_not_guided"] += 1
            return
        f = msg.coordinate_frame
        if f not in (M.MAV_FRAME_GLOBAL_INT, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
                     M.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT, M.MAV_FRAME_GLOBAL,
                     M.MAV_FRAME_GLOBAL_RELATIVE_ALT, M.MAV_FRAME_GLOBAL_TERRAIN_ALT):
            self._guided_stop(f"setpoint_frame:{f}")
            return
        alt = msg.alt - self.home.alt_m if f in (M.MAV_FRAME_GLOBAL_INT, M.MAV_FRAME_GLOBAL) \
            else msg.alt
        pos = (self.n, self.e, self.d)
        if not msg.type_mask & POS_IGNORE:  # any position bit set: the position is unused
            if not (abs(msg.lat_int) <= 900000000 and abs(msg.lon_int) <= 1800000000):
                self._guided_stop("setpoint_latlon")  # ArduCopter's check_latlng -> stop
                return
            pos = self.ned_of(msg.lat_int / 1e7, msg.lon_int / 1e7, alt)
        self._setpoint(msg.type_mask, pos, (msg.vx, msg.vy, msg.vz), msg.yaw)

    def _accepts_setpoints(self) -> bool:
        return self.mode == GUIDED

    def _guided_stop(self, why: str) -> None:
        """ArduCopter's mode_guided.init(true) on invalid input: brake (at the controller's
        acceleration and jerk) and hold where the copter stops."""
        self.stats.ignored[why] += 1
        self.tgt = (self.n, self.e, self.d)
        self.tgt_vel = (0.0, 0.0, 0.0)
        self.tgt_vel_t = self.t
        self.tgt_ff = None
        self.climb_to = None
        self.event("guided stop: " + why)

    def _setpoint(self, mask: int, pos: tuple, vel: tuple, yaw: float) -> None:
        """Apply a GUIDED setpoint as ArduCopter 4.x does: position and velocity are each used
        all-or-none (any one ignore bit set drops all three fields); an invalid combination or a
        NaN in a used field stops the vehicle (holds position)."""
        pos_used = not mask & POS_IGNORE
        vel_used = not mask & VEL_IGNORE
        if (pos_used and not all(map(math.isfinite, pos))) or \
                (vel_used and not all(map(math.isfinite, vel))):
            self._guided_stop("setpoint_nan")
            return
        if pos_used and self._fence_enabled() and not self._fence_allows(pos):
            # AC_Fence::check_destination_within_fence: the target is dropped without a word,
            # the copter carries on with what it was doing
            self.stats.ignored["setpoint_outside_fence"] += 1
            return
        if pos_used and self.climb_to is not None and self.landed:
            # a position target before the copter has left the ground ends the takeoff: it
            # stays on the ground and DISARM_DELAY after arming it disarms (SITL, DESIGN 4a)
            self.climb_to = None
            self.tgt = (self.n, self.e, self.d)
            self.event("takeoff cancelled by a setpoint")
            self.stats.ignored["setpoint_during_spool_up"] += 1
            return
        if pos_used:
            self.tgt = pos
            self.tgt_vel = None
            self.tgt_ff = vel if vel_used else None
            self.tgt_vel_t = self.t
            dn, de = pos[0] - self.n, pos[1] - self.e
            if math.hypot(dn, de) > 2.0:  # face the destination (WP_YAW_BEHAVIOR 2)
                self.yaw_track = math.atan2(de, dn)
        elif vel_used:
            self.tgt_vel = vel
            self.tgt_ff = None
            self.tgt_vel_t = self.t
            self.yaw_track = None
        else:  # acceleration-only (not modelled) or everything ignored: ArduCopter stops
            self._guided_stop("setpoint_invalid_mask")
            return
        self.yaw_target = yaw if not (mask >> 10) & 1 and math.isfinite(yaw) else None
        if self.climb_to is not None and pos_used:
            self.climb_to = None  # a new setpoint replaces the takeoff target
        self.stats.handled["setpoint"] += 1
