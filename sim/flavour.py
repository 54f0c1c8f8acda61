"""What makes the vehicle ArduCopter 4.7 to its clients: mode numbers and their checks, pre-arm
texts, the takeoff rule, the parameter protocol. The PX4 face (sim/px4.py) implements the same
small interface; the vehicle (sim/vehicle.py) calls it at these points and nowhere else.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

from cropduster_sim.consts import (
    ACCEPTED,
    ARMABLE,
    AUTO,
    FAILED,
    GUIDED,
    MODE_NAMES,
    NEEDS_POSITION,
    UNSUPPORTED,
    M,
    MavMessage,
    Mode,
    Params,
)
from cropduster_sim.consts import as_int as _i
from cropduster_sim.telemetry import home_known

if TYPE_CHECKING:
    from collections.abc import Callable

    from cropduster_sim.channel import Channel
    from cropduster_sim.view import VehicleView

DEFAULT_TAKEOFF_ALT_M = 2.5  # NAV_TAKEOFF with a NaN altitude
LAND_DETECT_S = 2.7  # touchdown -> disarm in LAND/RTL (SITL: 2.7 s, the land detector)


def param_name(raw: bytes | str) -> str:
    if isinstance(raw, bytes):
        raw = raw.decode("ascii", errors="replace")
    return raw.split("\x00", 1)[0].strip()


class ArduPilot:
    """ArduCopter 4.7 as SITL shows it (the vehicle's own parameter table is the wire's)."""

    autopilot_type = M.MAV_AUTOPILOT_ARDUPILOTMEGA
    sw_version = (4 << 24) | (5 << 16) | (0 << 8) | 255  # 4.5.0 official
    ekf_ready_text = "EKF3 IMU0 is using GPS"
    auto_waits_on_ground = True  # AUTO entered landed starts on MISSION_START
    ignored_messages: frozenset[str] = frozenset()
    initial_mode: Mode = 0  # STABILIZE
    arm_refused = FAILED  # the COMMAND_ACK result of an arm a check refuses

    def bind(self, v: VehicleView) -> None:
        """Called once the vehicle is built."""

    def commands(self) -> dict[int, Callable[..., int] | None]:
        """MAV_CMD handlers this flavour adds (a callable(v, p, frame, ch) -> result) or
        removes (None) from the vehicle's table."""
        return {}

    # ------------------------------------------------------------------ modes
    def custom_mode(self, v: VehicleView) -> int:
        return v.mode

    def set_mode(self, v: VehicleView, mode: Mode, reason: str = "") -> bool:
        """Copter::set_mode: refused (with ArduCopter's text) when unknown, when it needs a
        position before the estimate, AUTO without a mission."""
        if mode not in MODE_NAMES:
            v.text(M.MAV_SEVERITY_WARNING, f"Flight mode change failed: unknown mode {mode}")
            return False
        if mode in NEEDS_POSITION and not v.ekf_ready:
            v.text(M.MAV_SEVERITY_WARNING, f"Mode change to {MODE_NAMES[mode]} failed: requires position")
            return False
        if mode == AUTO and not v.auto.has_mission():
            v.text(M.MAV_SEVERITY_WARNING, "Mode change to AUTO failed: no mission")
            return False
        if mode != v.mode:
            v.enter_mode(mode, reason)
        return True

    def set_mode_message(self, v: VehicleView, msg: MavMessage, ch: Channel) -> None:
        """SET_MODE (the message): ArduCopter 4.7 changes mode and sends no COMMAND_ACK (only
        MAV_CMD_DO_SET_MODE is acked); the client sees the change in the HEARTBEAT that
        the mode change sends at once."""
        if msg.base_mode & M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            v.set_mode(msg.custom_mode)

    def do_set_mode(self, v: VehicleView, p: Params) -> int:
        if _i(p[0]) & M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            return ACCEPTED if v.set_mode(_i(p[1])) else FAILED
        return UNSUPPORTED

    # ------------------------------------------------------------------ arming, takeoff
    def prearm_failure(self, v: VehicleView) -> str:
        """Why arming fails now ('' if it may): the checks ArduCopter runs on an arm command,
        reported with its "Arm: " prefix (SITL: every mode fails until the EKF is ready)."""
        if not home_known(v):
            return "Arm: AHRS: waiting for home"
        if not v.ekf_ready:
            return "Arm: Accels inconsistent"  # what SITL says between home and the EKF
        if v.mode not in ARMABLE:
            return "Arm: Mode not armable"
        if v.batt_failsafe:
            return "PreArm: Battery failsafe"
        if v.fence.enabled() and v.fence.breach(v.body.position):
            return "PreArm: Vehicle breaching fence"
        return ""

    def disarmed(self, v: VehicleView, why: str) -> None:
        """Called once the vehicle has disarmed (``why``: "landed", "command", ...)."""

    def land_disarm_s(self, v: VehicleView) -> float:
        """Touchdown to disarm in LAND/RTL (ArduCopter's land detector)."""
        return LAND_DETECT_S

    def takeoff(self, v: VehicleView, p: Params) -> int:
        """NAV_TAKEOFF: GUIDED, armed, on the ground, after the estimate (and not in a GUIDED
        entered before it: the SITL quirk); param7 is the altitude above home."""
        alt = p[6]
        if not math.isfinite(alt):
            alt = DEFAULT_TAKEOFF_ALT_M
        if v.mode != GUIDED or not v.armed or not v.landed:
            return FAILED
        if not v.ekf_ready or v.guided_early or alt <= 0:
            return FAILED
        v.nav.takeoff(v.body.position, alt, v.t)
        v.event(f"takeoff {alt:.1f}")
        return ACCEPTED

    # ------------------------------------------------------------------ GUIDED, timers
    def accepts_setpoints(self, v: VehicleView) -> bool:
        return v.mode == GUIDED

    def setpoint_received(self, v: VehicleView) -> None:
        """Every position-target message, accepted or not."""

    def gcs_heartbeat(self, v: VehicleView, msg: MavMessage) -> None:
        """A HEARTBEAT from a client: one of any type from MAV_GCS_SYSID feeds the GCS
        failsafe (ArduPilot only looks at the system id)."""
        if msg.get_srcSystem() == int(v.params["MAV_GCS_SYSID"]):
            v.gcs_seen()

    def attach(self, v: VehicleView, ch: Channel) -> None:
        """A new client (ArduPilot streams nothing until asked)."""

    def timers(self, v: VehicleView) -> None:
        """Per physics step, after the vehicle's own timers."""

    # ------------------------------------------------------------------ parameters
    def param_count(self, v: VehicleView) -> int:
        return len(v.params)

    def param_values(self, v: VehicleView, start: int, stop: int) -> list[MavMessage]:
        return [v.params.param_value(n) for n in v.params.names[start:stop]]

    def param_read(self, v: VehicleView, msg: MavMessage, ch: Channel) -> None:
        if msg.param_index >= 0:  # by index; -1 means by name
            if msg.param_index < len(v.params):
                ch.send(v.params.param_value(v.params.names[msg.param_index]))
            return
        name = param_name(msg.param_id)
        if name in v.params:
            ch.send(v.params.param_value(name))
        else:
            v.stats.ignored["param_read:" + name] += 1

    def param_set(self, v: VehicleView, msg: MavMessage, ch: Channel) -> None:
        """Stored as sent; ArduPilot stays silent on unknown names."""
        name = param_name(msg.param_id)
        if v.params.set(name, msg.param_value, clamp=False) is None:
            v.stats.ignored["param_set:" + name] += 1
            return
        v.param_changed(name)
        v.broadcast(v.params.param_value(name))
