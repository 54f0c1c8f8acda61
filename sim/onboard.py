"""What an emulated ArduCopter keeps on board besides flying: its working folder (SITL's current
directory: ``scripts/`` beneath it), the MAVLink FTP server over that folder, and Lua scripting
(cropduster_sim.scripting) run against the vehicle, with the reboot that loads the scripts.

As ArduCopter 4.7 SITL (docs/autopilot-notes.md#lua-scripting): scripts load at boot only, when
SCR_ENABLE = 1 (the first client's connection boots the vehicle, MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN
reboots it, refused while armed); each physics step runs the scripts that are due; a reboot
restarts the boot clock (millis, the EKF's boot), forgets the GCS's heartbeat and returns the
vehicle to its initial mode. Unlike SITL, the emulator keeps its TCP clients and their message
streams through a reboot (SITL's process restarts and drops them).
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Any, Protocol

from cropduster_sim.consts import ACCEPTED, FAILED, M
from cropduster_sim.ftp_server import FtpServer
from cropduster_sim.outputs import Outputs
from cropduster_sim.scripting import ScriptHost
from cropduster_sim.view import VehicleView

if TYPE_CHECKING:
    from cropduster_sim.channel import Channel
    from cropduster_sim.sprayer import Sprayer
    from cropduster_sim.telemetry import Unsolicited


class Vehicle(VehicleView, Protocol):
    """What the on-board parts read and call on sim/vehicle.py's Vehicle (never imported)."""

    ground_since: float
    home_sent: bool
    unsolicited: Unsolicited
    sprayer: Sprayer
    _after_ack: Callable[[], None] | None

    def home_known(self) -> bool: ...
    def heartbeat(self) -> object: ...


SCRIPTS_DIR = "scripts"  # SITL's scripts folder, under its working directory


class ScriptFace:
    """The vehicle as its scripts see it (cropduster_sim.scripting.ScriptVehicle)."""

    def __init__(self, v: Vehicle) -> None:
        self.v = v

    def millis(self) -> int:
        """Milliseconds since boot (simulated)."""
        v = self.v
        return int((v.t - v.t_boot) * 1000.0)

    def gcs_last_seen_ms(self) -> int:
        """Boot time (ms) of the last HEARTBEAT from MAV_GCS_SYSID since boot; 0 if none."""
        v = self.v
        if v.last_gcs_hb is None or v.last_gcs_hb < v.t_boot:
            return 0
        return int((v.last_gcs_hb - v.t_boot) * 1000.0)

    def is_armed(self) -> bool:
        """Armed?"""
        return bool(self.v.armed)

    def mode_number(self) -> int:
        """ArduCopter's mode number."""
        return int(self.v.mode)

    def location(self) -> tuple[float, float, float] | None:
        """(lat, lon, altitude above home) once the EKF has an origin; None before."""
        v = self.v
        if not v.home_known():
            return None
        lat, lon, _ = v.geodetic()
        return lat, lon, v.alt_above_home

    def velocity_ned(self) -> tuple[float, float, float] | None:
        """The velocity (m/s north, east, down) once the EKF has an origin; None before."""
        v = self.v
        if not v.home_known():
            return None
        b = v.body
        return b.vn, b.ve, b.vd

    def override_output(self, output: int, pwm_us: int, timeout_ms: int) -> None:
        """set_output_pwm_chan_timeout on outputs 1..16 (others do not exist here)."""
        if 1 <= output <= 16:
            v = self.v
            before = v.outputs.pwm[output]
            if pwm_us < before and not v.outputs.overridden(output):
                v.event(f"script forced output {output} {before}->{pwm_us}")  # a running pump stopped
            v.outputs.override(output, pwm_us, v.t + timeout_ms / 1000.0)

    def send_text(self, severity: int, text: str) -> None:
        """STATUSTEXT to every client."""
        self.v.text(severity, text)

    def send_named_float(self, name: str, value: float) -> None:
        """NAMED_VALUE_FLOAT to every client."""
        v = self.v
        msg = M.MAVLink_named_value_float_message(self.millis() & 0xFFFFFFFF, name.encode("ascii"), value)
        v.broadcast(msg)

    def param_get(self, name: str) -> float | None:
        """A parameter's stored value, None if there is no such parameter."""
        return self.v.params.values.get(name)

    def param_set(self, name: str, value: float) -> bool:
        """Set an existing parameter (as PARAM_SET stores it); False if there is none."""
        v = self.v
        if v.params.set(name, value, clamp=False) is None:
            return False
        v.param_changed(name)
        return True

    def param_add(self, name: str, default: float) -> bool:
        """A script's new parameter (its stored value kept when it exists)."""
        return self.v.params.add(name, default)

    def mission_count(self) -> int:
        """The stored mission's items, home (item 0) included: 1 with no mission uploaded."""
        return max(len(self.v.auto.items), 1)

    def mission_nav_index(self) -> int:
        """The NAV item AUTO flies (the DO items before it have run), 0 when there is none."""
        a = self.v.auto
        return int(a.seq) if a.item is not None else 0

    def mission_item(self, index: int) -> tuple[float, ...] | None:
        """Item ``index`` as MISSION_ITEM_INT's fields (seq, frame, command, current, param1..4,
        x, y, z); None out of range."""
        items = self.v.auto.items
        if not 0 <= index < len(items):
            return None
        it = items[index]
        return (
            index,
            int(it.frame),
            int(it.command),
            1 if index == self.mission_nav_index() else 0,
            float(it.param1),
            float(it.param2),
            float(it.param3),
            float(it.param4),
            int(it.x),
            int(it.y),
            float(it.z),
        )


class Onboard:
    """One vehicle's working folder, FTP server and scripts (no scripts without ``scripting``:
    firmware built without Lua; neither without a folder: the PX4 face)."""

    def __init__(self, v: Vehicle, workdir: Path | None, scripting: bool = True) -> None:
        self.v = v
        self.workdir = workdir
        self.scripting = scripting
        self.ftp = FtpServer(workdir) if workdir is not None else None
        self.face = ScriptFace(v)
        self.host: ScriptHost | None = None
        self.boots = 0
        if workdir is not None:
            (workdir / SCRIPTS_DIR).mkdir(parents=True, exist_ok=True)

    def boot(self) -> None:
        """Load the scripts (a new Lua state), as at power-on; nothing without a folder."""
        if self.workdir is None or not self.scripting:
            return
        self.boots += 1
        self.host = ScriptHost(self.face)
        self.host.boot(self.workdir / SCRIPTS_DIR)

    def update(self) -> None:
        """Run the scripts that are due (after the physics step, on its time)."""
        self.v.outputs.now = self.v.t
        if self.host is not None:
            self.host.update()

    def file_transfer(self, msg: Any, ch: Channel) -> None:
        """FILE_TRANSFER_PROTOCOL: the replies go back to its sender."""
        if self.ftp is None:
            return
        for payload in self.ftp.handle(bytes(msg.payload)):
            ch.send(
                M.MAVLink_file_transfer_protocol_message(
                    0, msg.get_srcSystem(), msg.get_srcComponent(), list(payload)
                )
            )

    def reboot_command(self, p: tuple[float, ...]) -> int:
        """MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN: param1 1 reboots (after the ACK); refused armed."""
        v = self.v
        if int(round(p[0])) != 1:
            return int(ACCEPTED)
        if v.armed:
            return int(FAILED)
        v._after_ack = self.reboot
        return int(ACCEPTED)

    def reboot(self) -> None:
        """The vehicle restarts: boot clock and EKF boot anew, initial mode, outputs at their
        defaults, the GCS unheard, then the scripts load."""
        v = self.v
        v.event("reboot")
        v.t_boot = v.ground_since = v.t
        v.unsolicited.reset(v.t)
        v.ekf_ready = v.home_sent = False
        v.last_gcs_hb = None
        v.gcs_failsafe = False
        v.mode = int(getattr(v.flavour, "initial_mode", 0))
        pump = v.outputs.pump
        v.outputs = Outputs(v.params)
        v.outputs.pump = pump
        v.outputs.now = v.t
        v.sprayer.run(False)
        v.broadcast(v.heartbeat())
        self.boot()
