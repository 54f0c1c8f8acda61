"""The mission store and AUTO, its executor: items in order (DO items at once, NAV items until
reached), MISSION_CURRENT / MISSION_ITEM_REACHED, MISSION_SET_CURRENT; NAV items become
Navigator targets (sim/navigator.py), DO items go back to the vehicle (``AutoHost.do_item``).

As ArduCopter 4.7 (measured, docs/autopilot-notes.md#auto-waypoint-timing): a NAV_WAYPOINT leg
is an S-curve target (sim/wp_legs.py), reached when the target arrives at the waypoint (no
early acceptance by WPNAV_RADIUS); the next leg of a fast waypoint is built at the speed in
force and takes a DO_CHANGE_SPEED between the two as SCurve allows a leg under way
(`WaypointModel.changed`); RTL returns to the nearest rally point, or home when that
is nearer (RALLY_INCL_HOME 1).
"""

from __future__ import annotations

import math
from typing import Protocol

from cropduster.missionfiles.waypoint_model import WaypointModel
from cropduster_sim.consts import M
from cropduster_sim.mission_proto import FENCE, MISSION, RALLY, MissionItemInt
from cropduster_sim.navigator import Navigator
from cropduster_sim.params import ParamTable
from cropduster_sim.physics import Body
from cropduster_sim.wp_legs import Leg, LegPath

NAV_COMMANDS = frozenset(
    {
        M.MAV_CMD_NAV_TAKEOFF,
        M.MAV_CMD_NAV_WAYPOINT,
        M.MAV_CMD_NAV_LAND,
        M.MAV_CMD_NAV_RETURN_TO_LAUNCH,
        M.MAV_CMD_NAV_LOITER_TIME,
    }
)
LANDING_COMMANDS = (M.MAV_CMD_NAV_LAND, M.MAV_CMD_NAV_RETURN_TO_LAUNCH)


def new_store() -> dict[int, list[MissionItemInt]]:
    """Stored plans by mission_type (mission, fence, rally), as MISSION_ITEM_INT."""
    return {MISSION: [], FENCE: [], RALLY: []}


class AutoHost(Protocol):
    """What the executor needs from its vehicle."""

    t: float
    body: Body
    landed: bool
    params: ParamTable
    home_ned: tuple[float, float, float]

    def ned_of(self, lat: float, lon: float, alt_rel: float) -> tuple[float, float, float]: ...
    def item_ned(self, it: MissionItemInt) -> tuple[float, float, float]: ...
    def do_item(self, it: MissionItemInt) -> bool: ...  # run a DO item; False if not modelled
    def waypoint_radius_m(self) -> float: ...
    def broadcast(self, msg: object) -> None: ...
    def text(self, severity: int, s: str) -> None: ...
    def event(self, s: str) -> None: ...
    def mission_landed(self) -> None: ...
    def where(self) -> str: ...  # 'n,e,alt', for the events AUTO records


class Auto:
    """The mission (``store[MISSION]``, item 0 is home) and where AUTO is in it."""

    def __init__(self, store: dict[int, list[MissionItemInt]], nav: Navigator) -> None:
        self.store = store
        self.nav = nav
        self.seq = 0  # the current item (MISSION_CURRENT)
        self.item: MissionItemInt | None = None  # the NAV item being flown
        self.hold_until: float | None = None
        self.running = False

    @property
    def items(self) -> list[MissionItemInt]:
        return self.store[MISSION]

    def has_mission(self) -> bool:
        return len(self.store[MISSION]) > 1

    def flying(self, *commands: int) -> bool:
        """Running a NAV item with one of ``commands``."""
        return self.item is not None and self.item.command in commands

    def stored(self) -> None:
        """A new mission was uploaded: it starts from the beginning."""
        self.seq = 0
        self.running = False

    def stop(self) -> None:
        self.running = False

    def current_message(self) -> object:
        total = max(len(self.store[MISSION]), 1)
        state = (
            M.MISSION_STATE_ACTIVE
            if self.running
            else M.MISSION_STATE_NO_MISSION
            if total <= 1
            else M.MISSION_STATE_NOT_STARTED
        )
        return M.MAVLink_mission_current_message(self.seq, total, state, 0)

    def set_current(self, v: AutoHost, seq: int) -> bool:
        """MISSION_SET_CURRENT / DO_SET_MISSION_CURRENT: False when out of range."""
        if not 0 <= seq < max(len(self.store[MISSION]), 1):
            return False
        self.seq = seq
        if self.running:
            self.load(v, max(seq, 1))
        v.broadcast(self.current_message())
        return True

    def start(self, v: AutoHost, restart: bool = False) -> None:
        seq = 1 if restart or self.seq < 1 else self.seq
        self.running = True
        self.load(v, seq)

    def load(self, v: AutoHost, seq: int) -> None:
        """Start mission item ``seq`` (DO items run at once and the next item loads)."""
        items = self.store[MISSION]
        for _ in range(len(items) + 1):
            if seq >= len(items):
                self.item = None
                self.running = False
                self.nav.hold(v.body.position)
                v.text(M.MAV_SEVERITY_INFO, "Mission complete")
                return
            it = items[seq]
            self.seq = seq
            v.broadcast(self.current_message())
            if it.command in NAV_COMMANDS:
                self._nav_start(v, it)
                return
            v.do_item(it)
            v.broadcast(M.MAVLink_mission_item_reached_message(seq))
            seq += 1

    def _nav_start(self, v: AutoHost, it: MissionItemInt) -> None:
        self.item = it
        self.hold_until = None
        cmd = it.command
        b, nav = v.body, self.nav
        if cmd != M.MAV_CMD_NAV_WAYPOINT:
            nav.path = None
        if cmd == M.MAV_CMD_NAV_TAKEOFF:
            nav.takeoff(b.position, max(it.z, 1.0), v.t)
        elif cmd == M.MAV_CMD_NAV_WAYPOINT:
            self._leg_start(v, it)
            return
        elif cmd == M.MAV_CMD_NAV_LAND:
            n, e, _ = v.item_ned(it) if (it.x or it.y) else (b.n, b.e, 0)
            nav.land_at(n, e, b.d)
        elif cmd == M.MAV_CMD_NAV_RETURN_TO_LAUNCH:
            nav.start_rtl()
        elif cmd == M.MAV_CMD_NAV_LOITER_TIME:
            nav.hold(v.item_ned(it) if (it.x or it.y) else b.position)

    def _model(self, v: AutoHost) -> WaypointModel:
        p = v.params.values
        return WaypointModel(accel=max(p["WPNAV_ACCEL"], 50.0) / 100, jerk=max(p["WPNAV_JERK"], 1.0))

    def _speed(self, v: AutoHost) -> float:
        """The leg speed now: DO_CHANGE_SPEED's, else WPNAV_SPEED (m/s)."""
        nav = self.nav
        return nav.speed_override if nav.speed_override is not None else v.params.used["WPNAV_SPEED"] / 100

    def _leg_start(self, v: AutoHost, it: MissionItemInt) -> None:
        """A NAV_WAYPOINT: carry on with the leg already started toward it (a fast waypoint
        before it), or a new S-curve leg from the present target; look ahead to the next."""
        nav, model = self.nav, self._model(v)
        end = v.item_ned(it)
        path = nav.path.promote(end) if nav.path is not None else None
        if path is None:
            path = LegPath(Leg.between(nav.tgt, end, self._speed(v), model))
        nxt = self._next_leg(v, it, end, model) if it.param1 <= 0 else None
        if nxt is not None:
            (b, change), a = nxt, path.leg
            ua = (a.end[0] - a.start[0], a.end[1] - a.start[1])
            ub = (b.end[0] - b.start[0], b.end[1] - b.start[1])
            turn = abs(math.remainder(math.atan2(ub[1], ub[0]) - math.atan2(ua[1], ua[0]), math.tau))
            overlap = model.overlap_s(a.profile, b.profile, turn, v.waypoint_radius_m())
            if change is not None:  # run when this waypoint is reached, the next leg under way
                b.profile = model.changed(b.profile, change)
            path.set_next(b, overlap)
        nav.path = path
        nav.tgt = (path.leg.start[0], path.leg.start[1], end[2])
        dn, de = end[0] - path.leg.start[0], end[1] - path.leg.start[1]
        if math.hypot(dn, de) > 2.0:
            nav.yaw_track = math.atan2(de, dn)

    def _next_leg(
        self, v: AutoHost, it: MissionItemInt, end: tuple[float, float, float], model: WaypointModel
    ) -> tuple[Leg, float | None] | None:
        """The leg after ``it`` when the next NAV item is a waypoint, built at the speed in force
        now (AC_WPNav's set_wp_destination_next), and the speed of a DO_CHANGE_SPEED between
        the two (None without one). Without an overlap the next leg is not used: it starts
        from rest when ``it`` is reached, at the speed then in force."""
        speed: float | None = None
        for nxt in self.store[MISSION][it.seq + 1 :]:
            if nxt.command == M.MAV_CMD_DO_CHANGE_SPEED and nxt.param2 > 0:
                speed = nxt.param2
            elif nxt.command in NAV_COMMANDS:
                if nxt.command != M.MAV_CMD_NAV_WAYPOINT:
                    return None
                return Leg.between(end, v.item_ned(nxt), self._speed(v), model), speed
        return None

    def rtl_target(self, v: AutoHost) -> tuple[float, float, float]:
        """Where RTL goes: the nearest rally point, or home when nearer (RALLY_INCL_HOME)."""
        b, home = v.body, v.home_ned
        best, far = home, math.hypot(b.n - home[0], b.e - home[1])
        for r in self.store[RALLY]:
            n, e, _ = v.ned_of(r.x / 1e7, r.y / 1e7, r.z)
            if (d := math.hypot(b.n - n, b.e - e)) < far:
                best, far = (n, e, home[2]), d
        return best

    def step(self, v: AutoHost) -> None:
        """Is the NAV item reached? Then report it and load the next."""
        it = self.item
        if it is None or not self.running:
            return
        cmd = it.command
        b, nav = v.body, self.nav
        done = False
        if cmd == M.MAV_CMD_NAV_TAKEOFF:
            done = nav.climb_to is not None and abs(-b.d - nav.climb_to) < 0.3
            if done:
                nav.takeoff_done()
        elif cmd in (M.MAV_CMD_NAV_WAYPOINT, M.MAV_CMD_NAV_LOITER_TIME):
            tn, te, td = nav.tgt
            arrived = True
            if cmd == M.MAV_CMD_NAV_WAYPOINT and nav.path is not None:  # the S-curve target
                tn, te, _ = nav.path.leg.end
                arrived = nav.path.reached
                if nav.path.next is not None:  # a fast waypoint: by its target alone
                    tn, te, td = b.n, b.e, b.d
            dist = math.hypot(tn - b.n, te - b.e)
            radius = v.waypoint_radius_m() if cmd == M.MAV_CMD_NAV_WAYPOINT else 1.0
            if arrived and dist <= radius and abs(td - b.d) < 1.0:
                hold = it.param1
                if hold <= 0:
                    done = True
                elif self.hold_until is None:
                    self.hold_until = v.t + hold
                elif v.t >= self.hold_until:
                    done = True
        elif cmd in LANDING_COMMANDS:
            done = v.landed
        if done:
            v.event(f"reached {it.seq} at {v.where()}")
            v.broadcast(M.MAVLink_mission_item_reached_message(it.seq))
            if v.landed and cmd in LANDING_COMMANDS:
                v.mission_landed()
            self.load(v, it.seq + 1)
