"""AUTO: the mission executor. Loads mission items in order (DO items at once, NAV items until
reached), reports MISSION_CURRENT / MISSION_ITEM_REACHED, and starts on MISSION_START when
landed (ArduCopter) or at once in the air.

A mixin of sim.vehicle.Vehicle (sets its targets and sprayer; not used on its own).
"""

from __future__ import annotations

import math

from sim.consts import ACCEPTED, AUTO, FAILED, M
from sim.consts import as_int as _i
from sim.mission_proto import MISSION, Item


class AutoMixin:
    """Mission execution of a Vehicle."""

    def _h_mission_set_current(self, msg, ch) -> None:
        self._set_mission_current(msg.seq)

    def _c_mission_start(self, p, frame, ch) -> int:
        if self.mode != AUTO or not self.armed:
            return FAILED
        self._auto_start(restart=True)
        return ACCEPTED

    def _c_set_mission_current(self, p, frame, ch) -> int:
        return ACCEPTED if self._set_mission_current(_i(p[0])) else FAILED

    def _set_mission_current(self, seq: int) -> bool:
        items = self.store[MISSION]
        if not 0 <= seq < max(len(items), 1):
            return False
        self.mission_seq = seq
        if self.mode == AUTO and self.auto_running:
            self._auto_load(max(seq, 1))
        self.broadcast(self.build(M.MAVLINK_MSG_ID_MISSION_CURRENT))
        return True

    def _auto_start(self, restart: bool = False) -> None:
        seq = 1 if restart or self.mission_seq < 1 else self.mission_seq
        self.auto_running = True
        self._auto_load(seq)

    def _auto_load(self, seq: int) -> None:
        """Start mission item ``seq`` (DO items run at once and the next item loads)."""
        items = self.store[MISSION]
        for _ in range(len(items) + 1):
            if seq >= len(items):
                self.auto_item = None
                self.auto_running = False
                self.tgt = (self.n, self.e, self.d)
                self.text(M.MAV_SEVERITY_INFO, "Mission complete")
                return
            it = items[seq]
            self.mission_seq = seq
            self.broadcast(self.build(M.MAVLINK_MSG_ID_MISSION_CURRENT))
            cmd = it.command
            if cmd == M.MAV_CMD_DO_SET_SERVO:
                self._c_do_set_servo((it.param1, it.param2, 0, 0, 0, 0, 0), None, None)
            elif cmd == M.MAV_CMD_DO_SPRAYER:
                self.set_sprayer(it.param1 >= 0.5)
            elif cmd == M.MAV_CMD_DO_CHANGE_SPEED:
                if it.param2 > 0:
                    self.speed_override = float(it.param2)
            elif cmd in (M.MAV_CMD_NAV_TAKEOFF, M.MAV_CMD_NAV_WAYPOINT, M.MAV_CMD_NAV_LAND,
                         M.MAV_CMD_NAV_RETURN_TO_LAUNCH, M.MAV_CMD_NAV_LOITER_TIME):
                self._auto_nav_start(it)
                return
            else:
                self.stats.ignored[f"mission_cmd:{cmd}"] += 1
            self.broadcast(M.MAVLink_mission_item_reached_message(seq))
            seq += 1

    def _item_ned(self, it: Item) -> tuple[float, float, float]:
        alt = it.z
        if it.frame in (M.MAV_FRAME_GLOBAL, M.MAV_FRAME_GLOBAL_INT):
            alt = it.z - self.home.alt_m
        if it.x == 0 and it.y == 0:
            return self.n, self.e, self.home_ned[2] - alt if alt != 0 else self.d
        return self.ned_of(it.x / 1e7, it.y / 1e7, alt)

    def _auto_nav_start(self, it: Item) -> None:
        self.auto_item = it
        self.auto_hold_until = None
        cmd = it.command
        if cmd == M.MAV_CMD_NAV_TAKEOFF:
            self._start_climb(max(it.z, 1.0))
        elif cmd == M.MAV_CMD_NAV_WAYPOINT:
            self.tgt = self._item_ned(it)
        elif cmd == M.MAV_CMD_NAV_LAND:
            n, e, _ = self._item_ned(it) if (it.x or it.y) else (self.n, self.e, 0)
            self.tgt = (n, e, self.d)
            self.rtl_stage = "return"
        elif cmd == M.MAV_CMD_NAV_RETURN_TO_LAUNCH:
            self.rtl_stage = "climb"
        elif cmd == M.MAV_CMD_NAV_LOITER_TIME:
            self.tgt = self._item_ned(it) if (it.x or it.y) else (self.n, self.e, self.d)

    def _auto_step(self) -> None:
        it = self.auto_item
        if it is None or not self.auto_running:
            return
        cmd = it.command
        done = False
        if cmd == M.MAV_CMD_NAV_TAKEOFF:
            done = self.climb_to is not None and abs(self.alt - self.climb_to) < 0.3
            if done:
                self.climb_to = None
        elif cmd in (M.MAV_CMD_NAV_WAYPOINT, M.MAV_CMD_NAV_LOITER_TIME):
            dist = math.hypot(self.tgt[0] - self.n, self.tgt[1] - self.e)
            radius = self.params.used["WPNAV_RADIUS"] / 100 \
                if cmd == M.MAV_CMD_NAV_WAYPOINT else 1.0
            if dist <= radius and abs(self.tgt[2] - self.d) < 1.0:
                hold = it.param1
                if hold <= 0:
                    done = True
                elif self.auto_hold_until is None:
                    self.auto_hold_until = self.t + hold
                elif self.t >= self.auto_hold_until:
                    done = True
        elif cmd in (M.MAV_CMD_NAV_LAND, M.MAV_CMD_NAV_RETURN_TO_LAUNCH):
            done = self.landed
        if done:
            self.event(f"reached {it.seq} at {self._where()}")
            self.broadcast(M.MAVLink_mission_item_reached_message(it.seq))
            if self.landed and cmd in (M.MAV_CMD_NAV_LAND, M.MAV_CMD_NAV_RETURN_TO_LAUNCH):
                self.disarm(why="mission landed")
            self._auto_load(it.seq + 1)
