"""The vehicle's inbound messages other than commands: which messages it obeys, the GCS
heartbeat, parameters, data streams, GUIDED setpoints, TIMESYNC and PING.

A mixin of sim/vehicle.py's Vehicle: handlers are looked up by name in ``HANDLERS``, so a
subclass's ``_h_*`` override is the one dispatched."""

from __future__ import annotations

from typing import TYPE_CHECKING, Protocol

from cropduster_sim import guided
from cropduster_sim.consts import M, MavMessage
from cropduster_sim.streams import DATA_STREAMS

if TYPE_CHECKING:
    from collections import Counter
    from collections.abc import Callable

    from cropduster_sim.channel import Channel
    from cropduster_sim.counters import BoundedCounter
    from cropduster_sim.flavour import ArduPilot
    from cropduster_sim.onboard import Onboard
    from cropduster_sim.view import VehicleHost as Host
else:
    Host = object  # the type checker's base: what the handlers read on the vehicle


class InboundStats(Protocol):
    """What the handlers count (sim/vehicle.py's Stats has these)."""

    ignored: BoundedCounter
    handled: Counter


HANDLERS = {  # message type -> handler method name (COMMAND_*: sim/commands.py)
    "HEARTBEAT": "_h_heartbeat",
    "SET_MODE": "_h_set_mode",
    "COMMAND_LONG": "_h_command_long",
    "COMMAND_INT": "_h_command_int",
    "PARAM_REQUEST_LIST": "_h_param_request_list",
    "PARAM_REQUEST_READ": "_h_param_request_read",
    "PARAM_SET": "_h_param_set",
    "REQUEST_DATA_STREAM": "_h_request_data_stream",
    "SET_POSITION_TARGET_LOCAL_NED": "_h_set_position_target_local_ned",
    "SET_POSITION_TARGET_GLOBAL_INT": "_h_set_position_target_global_int",
    "MISSION_SET_CURRENT": "_h_mission_set_current",
    "TIMESYNC": "_h_timesync",
    "PING": "_h_ping",
    "FILE_TRANSFER_PROTOCOL": "_h_file_transfer_protocol",
}


class MessageHandlers(Host):
    """Handlers of the messages a client sends a vehicle (commands aside)."""

    _handlers = HANDLERS

    # what the handlers read on the vehicle (sim/vehicle.py) beyond sim/view.py's VehicleHost
    flavour: ArduPilot
    stats: InboundStats
    onboard: Onboard
    gcs_failsafe: bool
    last_gcs_hb: float | None
    _handle: dict[str, Callable[[MavMessage, Channel], None]]

    def handle(self, msg: MavMessage, ch: Channel) -> None:
        """Obey one decoded message from a client (ignoring, and counting, what is not for us)."""
        kind = msg.get_type()
        ts = getattr(msg, "target_system", None)
        if ts is not None and ts not in (0, self.sysid):
            self.stats.ignored["other_system"] += 1
            return
        tc = getattr(msg, "target_component", None)
        if tc is not None and tc not in (0, 1):
            self.stats.ignored["other_component"] += 1
            return
        fn = self._handle.get(kind)
        if fn is None:
            if (
                ch.transfers is not None
                and kind.startswith("MISSION_")
                and ch.transfers.handle(msg, ch.send, self.t)
            ):
                self.stats.handled[kind] += 1
                return
            self.stats.ignored["unhandled:" + kind] += 1
            return
        self.stats.handled[kind] += 1
        fn(msg, ch)

    def _h_heartbeat(self, msg: MavMessage, ch: Channel) -> None:
        self.flavour.gcs_heartbeat(self, msg)

    def gcs_seen(self) -> None:
        """A heartbeat from the GCS: the GCS failsafe's clock restarts (and it clears)."""
        self.last_gcs_hb = self.t
        if self.gcs_failsafe:
            self.gcs_failsafe = False
            self.text(M.MAV_SEVERITY_INFO, "GCS Failsafe Cleared")

    def _h_file_transfer_protocol(self, msg: MavMessage, ch: Channel) -> None:
        """MAVLink FTP into the vehicle's working folder (sim/onboard.py)."""
        self.onboard.file_transfer(msg, ch)

    def _h_set_mode(self, msg: MavMessage, ch: Channel) -> None:
        self.flavour.set_mode_message(self, msg, ch)

    def _h_param_request_list(self, msg: MavMessage, ch: Channel) -> None:
        """Sent PARAMS_PER_TICK at a time by emit(), so one small packet cannot stall the loop."""
        ch.scheduler.start_param_list()

    def _h_param_request_read(self, msg: MavMessage, ch: Channel) -> None:
        self.flavour.param_read(self, msg, ch)

    def _h_param_set(self, msg: MavMessage, ch: Channel) -> None:
        self.flavour.param_set(self, msg, ch)

    def param_changed(self, name: str) -> None:
        """A stored parameter changed (PARAM_SET): refresh what caches it."""
        if name.startswith("SERVO"):
            self.outputs.refresh()
        if name == "SIM_TANK_L" and not self.armed:
            self.tank.fill(self.params.used[name])

    _param_changed = param_changed

    def _refresh_outputs(self) -> None:
        self.outputs.refresh()

    def _h_request_data_stream(self, msg: MavMessage, ch: Channel) -> None:
        sched = ch.scheduler
        for mid in DATA_STREAMS.get(msg.req_stream_id, ()):
            if msg.start_stop and msg.req_message_rate > 0:
                sched.request(mid, 1.0 / msg.req_message_rate, self.t)
            else:
                sched.stop(mid)

    def _h_set_position_target_local_ned(self, msg: MavMessage, ch: Channel) -> None:
        self.flavour.setpoint_received(self)
        if not self.flavour.accepts_setpoints(self):
            self.stats.ignored["setpoint_not_guided"] += 1
            return
        b = self.body
        self._setpoint(guided.decode_local(msg, b.position, b.yaw))

    def _h_set_position_target_global_int(self, msg: MavMessage, ch: Channel) -> None:
        self.flavour.setpoint_received(self)
        if not self.flavour.accepts_setpoints(self):
            self.stats.ignored["setpoint_not_guided"] += 1
            return
        self._setpoint(guided.decode_global(msg, self.body.position, self.home.alt_m, self.ned_of))

    def _setpoint(self, sp: guided.Setpoint) -> None:
        """Apply a decoded GUIDED setpoint to the Navigator as ArduCopter 4.x does."""
        if sp.invalid:
            self._guided_stop(sp.invalid)
            return
        here = self.body.position
        nav = self.nav
        if sp.pos is not None:
            if self.fence.enabled() and not self.fence.allows(sp.pos):
                # AC_Fence::check_destination_within_fence: the target is dropped without a
                # word, the copter carries on with what it was doing
                self.stats.ignored["setpoint_outside_fence"] += 1
                return
            if nav.climb_to is not None and self.landed:
                # a position target before the copter has left the ground ends the takeoff: it
                # stays on the ground and DISARM_DELAY after arming it disarms (SITL;
                # docs/autopilot-notes.md#takeoff)
                nav.cancel_takeoff(here)
                self.event("takeoff cancelled by a setpoint")
                self.stats.ignored["setpoint_during_spool_up"] += 1
                return
            nav.go_to(sp.pos, here, self.t, ff=sp.vel, yaw=sp.yaw)
        else:
            if sp.vel is None:  # guided.decode_*: a setpoint with neither is invalid
                raise ValueError("setpoint with neither position nor velocity")
            nav.fly_velocity(sp.vel, self.t, yaw=sp.yaw)
        self.stats.handled["setpoint"] += 1

    def _guided_stop(self, why: str) -> None:
        """Invalid GUIDED input: brake and hold where the copter stops (counted)."""
        self.stats.ignored[why] += 1
        self.nav.stop(self.body.position, self.t)
        self.event("guided stop: " + why)

    def _h_mission_set_current(self, msg: MavMessage, ch: Channel) -> None:
        self.auto.set_current(self, msg.seq)

    def _h_timesync(self, msg: MavMessage, ch: Channel) -> None:
        """Answer a TIMESYNC request (tc1 = 0) with our clock in ns, as ArduPilot does."""
        if msg.tc1 == 0:
            ch.send(M.MAVLink_timesync_message(int(self.t * 1e9), msg.ts1))

    def _h_ping(self, msg: MavMessage, ch: Channel) -> None:
        """Answer a broadcast PING request by echoing it to the sender."""
        if msg.target_system == 0:
            ch.send(
                M.MAVLink_ping_message(msg.time_usec, msg.seq, msg.get_srcSystem(), msg.get_srcComponent())
            )
