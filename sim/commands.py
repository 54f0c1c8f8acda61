"""The vehicle's commands: COMMAND_LONG / COMMAND_INT, one COMMAND_ACK each, and the handler of
every MAV_CMD the copter obeys (arming, modes, streams, home, servo and sprayer), plus AUTO's DO
items, which run the same code.

A mixin of sim/vehicle.py's Vehicle: commands are looked up by name in ``COMMANDS``, so a
subclass's ``_c_*`` override is the one dispatched; the flavour may add or remove commands."""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

from cropduster.geo import GeoOrigin
from cropduster_sim.consts import (
    ACCEPTED,
    AUTO,
    DENIED,
    FAILED,
    GUIDED,
    LAND,
    RTL,
    UNSUPPORTED,
    M,
    MavMessage,
    Params,
)
from cropduster_sim.consts import as_int as _i
from cropduster_sim.streams import STREAMABLE

if TYPE_CHECKING:
    from collections.abc import Callable

    from cropduster_sim.channel import Channel
    from cropduster_sim.flavour import ArduPilot
    from cropduster_sim.messages import InboundStats
    from cropduster_sim.mission_proto import MissionItemInt
    from cropduster_sim.onboard import Onboard
    from cropduster_sim.sprayer import Sprayer
    from cropduster_sim.view import VehicleHost as Host
else:
    Host = object  # the type checker's base: what the commands read on the vehicle

FORCE_ARM_MAGIC, FORCE_DISARM_MAGIC = 2989, 21196  # ArduPilot's param2 values
LOCATION_ALT_MAX_M = 83000.0  # ArduPilot's Location.alt limit (AP_Common/Location.h)


class CommandHandlers(Host):
    """COMMAND_LONG / COMMAND_INT and the MAV_CMD handlers (``_c_*``, each returns a MAV_RESULT)."""

    # what the commands read and call on the vehicle (sim/vehicle.py) beyond sim/view.py's VehicleHost
    home_sent: bool
    flavour: ArduPilot
    stats: InboundStats
    sprayer: Sprayer
    onboard: Onboard
    _commands: dict[int, Callable[[Params, int | None, Channel], int]]
    _after_ack: Callable[[], None] | None
    arm: Callable[[bool], int]
    disarm: Callable[[bool, str], int]
    build: Callable[[int], object | None]
    home_known: Callable[[], bool]

    def _h_command_long(self, msg: MavMessage, ch: Channel) -> None:
        p = (msg.param1, msg.param2, msg.param3, msg.param4, msg.param5, msg.param6, msg.param7)
        self._command(msg, msg.command, p, None, ch)

    def _h_command_int(self, msg: MavMessage, ch: Channel) -> None:
        p = (msg.param1, msg.param2, msg.param3, msg.param4, msg.x / 1e7, msg.y / 1e7, msg.z)
        self._command(msg, msg.command, p, msg.frame, ch)

    def _command(self, msg: MavMessage, cmd: int, p: Params, frame: int | None, ch: Channel) -> None:
        """One COMMAND_ACK for every command: UNSUPPORTED for unknown ones, FAILED when a
        handler raises on bad parameters; a reply the command asked for goes after the ACK."""
        fn = self._commands.get(cmd)
        try:
            result = UNSUPPORTED if fn is None else fn(p, frame, ch)
        except (ValueError, OverflowError):
            result = FAILED
        if fn is None:
            self.stats.ignored[f"command:{cmd}"] += 1
        ch.send(M.MAVLink_command_ack_message(cmd, result, 0, 0, msg.get_srcSystem(), msg.get_srcComponent()))
        post = self._after_ack
        if post is not None:
            self._after_ack = None
            post()

    def _reply_after_ack(self, ch: Channel, msg: object) -> None:
        self._after_ack = lambda: ch.send(msg)

    def _c_arm(self, p: Params, frame: int | None, ch: Channel) -> int:
        if p[0] >= 0.5:
            return self.arm(_i(p[1]) == FORCE_ARM_MAGIC)
        return self.disarm(_i(p[1]) == FORCE_DISARM_MAGIC, "command")

    def _c_takeoff(self, p: Params, frame: int | None, ch: Channel) -> int:
        return self.flavour.takeoff(self, p)

    def _c_land(self, p: Params, frame: int | None, ch: Channel) -> int:
        return ACCEPTED if self.set_mode(LAND) else FAILED

    def _c_rtl(self, p: Params, frame: int | None, ch: Channel) -> int:
        return ACCEPTED if self.set_mode(RTL) else FAILED

    def _c_do_set_mode(self, p: Params, frame: int | None, ch: Channel) -> int:
        return self.flavour.do_set_mode(self, p)

    def _c_set_message_interval(self, p: Params, frame: int | None, ch: Channel) -> int:
        mid, us = _i(p[0]), p[1]
        if mid not in STREAMABLE:
            return FAILED
        if us < 0:
            ch.scheduler.stop(mid)
        else:  # 0: the message's default interval
            ch.scheduler.request(mid, STREAMABLE[mid] if us == 0 else us / 1e6, self.t)
        return ACCEPTED

    def _c_get_message_interval(self, p: Params, frame: int | None, ch: Channel) -> int:
        mid = _i(p[0])
        s = ch.scheduler.interval(mid)
        ch.send(M.MAVLink_message_interval_message(mid, int(s * 1e6) if s is not None else -1))
        return ACCEPTED

    def _c_request_message(self, p: Params, frame: int | None, ch: Channel) -> int:
        msg = self.build(_i(p[0]))
        if msg is None:
            return FAILED
        self._reply_after_ack(ch, msg)
        return ACCEPTED

    def _c_request_autopilot_version(self, p: Params, frame: int | None, ch: Channel) -> int:
        self._reply_after_ack(ch, self.build(M.MAVLINK_MSG_ID_AUTOPILOT_VERSION))
        return ACCEPTED

    def _c_get_home(self, p: Params, frame: int | None, ch: Channel) -> int:
        if not self.home_known():
            return FAILED
        self._reply_after_ack(ch, self.build(M.MAVLINK_MSG_ID_HOME_POSITION))
        return ACCEPTED

    def _c_change_speed(self, p: Params, frame: int | None, ch: Channel) -> int:
        if p[1] > 0:
            self.nav.set_speed(float(p[1]))
            return ACCEPTED
        return FAILED if p[1] < -1.5 else ACCEPTED

    def _c_set_home(self, p: Params, frame: int | None, ch: Channel) -> int:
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
        self.fence.move_home(self.home_ned)
        self.home_sent = False
        return ACCEPTED

    def _c_reposition(self, p: Params, frame: int | None, ch: Channel) -> int:
        if self.mode != GUIDED and not self.set_mode(GUIDED):
            return FAILED
        lat, lon, alt = p[4], p[5], p[6]
        if frame in (M.MAV_FRAME_GLOBAL, M.MAV_FRAME_GLOBAL_INT):
            alt = alt - self.home.alt_m
        if not (math.isfinite(lat) and math.isfinite(lon)):
            return FAILED
        self.nav.reposition(self.ned_of(lat, lon, alt if math.isfinite(alt) else self.alt))
        return ACCEPTED

    def _c_do_set_servo(self, p: Params, frame: int | None, ch: Channel | None) -> int:
        chan, pwm = _i(p[0]), _i(p[1])
        if not 1 <= chan <= 16:
            return FAILED
        if not self.outputs.settable(chan):
            self.text(M.MAV_SEVERITY_INFO, f"ServoRelayEvent: Channel {chan} is already in use")
            return FAILED
        self.outputs.set(chan, pwm)
        return ACCEPTED

    def _c_reboot(self, p: Params, frame: int | None, ch: Channel) -> int:
        """MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN (sim/onboard.py)."""
        return self.onboard.reboot_command(p)

    def _c_do_sprayer(self, p: Params, frame: int | None, ch: Channel) -> int:
        if not self.params["SPRAY_ENABLE"]:
            return FAILED
        self.set_sprayer(p[0] >= 0.5)
        return ACCEPTED

    def set_sprayer(self, on: bool) -> None:
        """DO_SPRAYER on/off: on only permits spraying (AC_Sprayer::run); off stops the pump."""
        self.sprayer.run(on)
        if not on:
            self.outputs.sprayer(None)

    def _c_mission_start(self, p: Params, frame: int | None, ch: Channel) -> int:
        if self.mode != AUTO or not self.armed:
            return FAILED
        self.auto.start(self, restart=True)
        return ACCEPTED

    def _c_set_mission_current(self, p: Params, frame: int | None, ch: Channel) -> int:
        return ACCEPTED if self.auto.set_current(self, _i(p[0])) else FAILED

    # AUTO's DO items (sim/auto.py calls this)
    def do_item(self, it: MissionItemInt) -> bool:
        """A mission DO item: DO_SET_SERVO, DO_SPRAYER, DO_CHANGE_SPEED (others counted)."""
        cmd = it.command
        if cmd == M.MAV_CMD_DO_SET_SERVO:
            self._c_do_set_servo((it.param1, it.param2, 0, 0, 0, 0, 0), None, None)
        elif cmd == M.MAV_CMD_DO_SPRAYER:
            self.set_sprayer(it.param1 >= 0.5)
        elif cmd == M.MAV_CMD_DO_CHANGE_SPEED:
            if it.param2 > 0:
                self.nav.set_speed(float(it.param2))
        else:
            self.stats.ignored[f"mission_cmd:{cmd}"] += 1
            return False
        return True


COMMANDS = {  # MAV_CMD -> handler method name
    M.MAV_CMD_COMPONENT_ARM_DISARM: "_c_arm",
    M.MAV_CMD_NAV_TAKEOFF: "_c_takeoff",
    M.MAV_CMD_NAV_LAND: "_c_land",
    M.MAV_CMD_NAV_RETURN_TO_LAUNCH: "_c_rtl",
    M.MAV_CMD_DO_SET_MODE: "_c_do_set_mode",
    M.MAV_CMD_SET_MESSAGE_INTERVAL: "_c_set_message_interval",
    M.MAV_CMD_GET_MESSAGE_INTERVAL: "_c_get_message_interval",
    M.MAV_CMD_REQUEST_MESSAGE: "_c_request_message",
    M.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES: "_c_request_autopilot_version",
    M.MAV_CMD_GET_HOME_POSITION: "_c_get_home",
    M.MAV_CMD_DO_SET_SERVO: "_c_do_set_servo",
    M.MAV_CMD_DO_SPRAYER: "_c_do_sprayer",
    M.MAV_CMD_DO_CHANGE_SPEED: "_c_change_speed",
    M.MAV_CMD_MISSION_START: "_c_mission_start",
    M.MAV_CMD_DO_SET_MISSION_CURRENT: "_c_set_mission_current",
    M.MAV_CMD_DO_SET_HOME: "_c_set_home",
    M.MAV_CMD_DO_REPOSITION: "_c_reposition",
    M.MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN: "_c_reboot",
}
