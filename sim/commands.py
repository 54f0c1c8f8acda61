"""COMMAND_LONG / COMMAND_INT: the ACK policy (one COMMAND_ACK for every command, UNSUPPORTED for
unknown ones, FAILED when a handler raises on bad parameters) and the MAV_CMD handlers that are
not sprayer or mission ones (those live in sim/sprayer.py and sim/auto.py).

A mixin of sim.vehicle.Vehicle (acts on it; not used on its own).
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

from cropduster.geo import GeoOrigin
from sim.consts import ACCEPTED, DENIED, FAILED, GUIDED, LAND, RTL, UNSUPPORTED, M
from sim.consts import as_int as _i
from sim.telemetry import STREAMABLE

if TYPE_CHECKING:
    from sim.vehicle import Channel

FORCE_ARM_MAGIC, FORCE_DISARM_MAGIC = 2989, 21196  # ArduPilot's param2 values
LOCATION_ALT_MAX_M = 83000.0  # ArduPilot's Location.alt limit (AP_Common/Location.h)
MIN_STREAM_INTERVAL_S = 0.02  # SET_MESSAGE_INTERVAL capped at 50 Hz (simulated)


class CommandsMixin:
    """Command dispatch, ACKs and the general MAV_CMD handlers of a Vehicle."""

    def _h_command_long(self, msg, ch) -> None:
        p = (msg.param1, msg.param2, msg.param3, msg.param4, msg.param5, msg.param6, msg.param7)
        self._command(msg, msg.command, p, None, ch)

    def _h_command_int(self, msg, ch) -> None:
        p = (msg.param1, msg.param2, msg.param3, msg.param4, msg.x / 1e7, msg.y / 1e7, msg.z)
        self._command(msg, msg.command, p, msg.frame, ch)

    def _command(self, msg, cmd: int, p: tuple, frame: int | None, ch: Channel) -> None:
        fn = self._commands.get(cmd)
        try:
            result = UNSUPPORTED if fn is None else getattr(self, fn)(p, frame, ch)
        except (ValueError, OverflowError):
            result = FAILED
        if fn is None:
            self.stats.ignored[f"command:{cmd}"] += 1
        ch.send(M.MAVLink_command_ack_message(cmd, result, 0, 0, msg.get_srcSystem(),
                                              msg.get_srcComponent()))
        post = getattr(self, "_after_ack", None)
        if post is not None:
            self._after_ack = None
            post()

    def _c_arm(self, p, frame, ch) -> int:
        if p[0] >= 0.5:
            return self.arm(_i(p[1]) == FORCE_ARM_MAGIC)
        return self.disarm(_i(p[1]) == FORCE_DISARM_MAGIC, "command")

    def _c_takeoff(self, p, frame, ch) -> int:
        alt = p[6]
        if not math.isfinite(alt):
            alt = self._default_takeoff_alt()
        if self.mode != GUIDED or not self.armed or not self.landed:
            return FAILED
        if not self.ekf_ready or self.guided_early or alt <= 0:
            return FAILED
        self._start_climb(alt)
        self.event(f"takeoff {alt:.1f}")
        return ACCEPTED

    def _default_takeoff_alt(self) -> float:
        return 2.5

    def _c_land(self, p, frame, ch) -> int:
        return ACCEPTED if self.set_mode(LAND) else FAILED

    def _c_rtl(self, p, frame, ch) -> int:
        return ACCEPTED if self.set_mode(RTL) else FAILED

    def _c_do_set_mode(self, p, frame, ch) -> int:
        if _i(p[0]) & M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            return ACCEPTED if self.set_mode(_i(p[1])) else FAILED
        return UNSUPPORTED

    def _c_set_message_interval(self, p, frame, ch) -> int:
        mid, us = _i(p[0]), p[1]
        if mid not in STREAMABLE:
            return FAILED
        if us < 0:
            ch.streams.pop(mid, None)
        else:
            ch.streams[mid] = [STREAMABLE[mid] if us == 0 else max(us / 1e6, MIN_STREAM_INTERVAL_S),
                               self.t]
        return ACCEPTED

    def _c_get_message_interval(self, p, frame, ch) -> int:
        mid = _i(p[0])
        s = ch.streams.get(mid)
        ch.send(M.MAVLink_message_interval_message(mid, int(s[0] * 1e6) if s else -1))
        return ACCEPTED

    def _c_request_message(self, p, frame, ch) -> int:
        mid = _i(p[0])
        msg = self.build(mid)
        if msg is None:
            return FAILED
        self._after_ack = lambda: ch.send(msg)
        return ACCEPTED

    def _c_request_autopilot_version(self, p, frame, ch) -> int:
        msg = self.build(M.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
        self._after_ack = lambda: ch.send(msg)
        return ACCEPTED

    def _c_get_home(self, p, frame, ch) -> int:
        if not self.home_known():
            return FAILED
        msg = self.build(M.MAVLINK_MSG_ID_HOME_POSITION)
        self._after_ack = lambda: ch.send(msg)
        return ACCEPTED

    def _c_change_speed(self, p, frame, ch) -> int:
        if p[1] > 0:
            self.speed_override = float(p[1])
            return ACCEPTED
        return FAILED if p[1] < -1.5 else ACCEPTED

    def _c_set_home(self, p, frame, ch) -> int:
        if p[0] >= 0.5:
            lat, lon, alt = self.geodetic()
        else:
            lat, lon, alt = p[4], p[5], p[6]
        if not (math.isfinite(lat) and math.isfinite(lon) and abs(lat) <= 90 and abs(lon) <= 180):
            return FAILED
        if not (math.isfinite(alt) and abs(alt) <= LOCATION_ALT_MAX_M):
            return DENIED  # as SITL: an altitude a Location cannot hold is refused, home unchanged
        # home moves; the EKF origin (LOCAL_NED's zero) and the vehicle's local position do not
        self.home = GeoOrigin(lat, lon, alt)
        e, n, u = self.origin.to_enu(lat, lon, alt)
        self.home_ned = (n, e, -u)
        self.home_sent = False
        return ACCEPTED

    def _c_reposition(self, p, frame, ch) -> int:
        if self.mode != GUIDED and not self.set_mode(GUIDED):
            return FAILED
        lat, lon, alt = p[4], p[5], p[6]
        if frame in (M.MAV_FRAME_GLOBAL, M.MAV_FRAME_GLOBAL_INT):
            alt = alt - self.home.alt_m
        if not (math.isfinite(lat) and math.isfinite(lon)):
            return FAILED
        self.tgt = self.ned_of(lat, lon, alt if math.isfinite(alt) else self.alt)
        self.tgt_vel = None
        return ACCEPTED

    def _c_accepted(self, p, frame, ch) -> int:
        return ACCEPTED
