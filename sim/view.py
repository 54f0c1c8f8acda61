"""What a vehicle's face (sim/flavour.py, sim/px4.py) and its message builders (sim/telemetry.py)
may read and call on it: a Protocol that sim/vehicle.py's Vehicle implements (its mixins derive
from ``VehicleHost`` for the type checker), so those modules never import the vehicle."""

from __future__ import annotations

from typing import TYPE_CHECKING, Protocol

if TYPE_CHECKING:
    from cropduster.geo import GeoOrigin
    from cropduster_sim.auto import Auto, AutoHost
    from cropduster_sim.battery import Battery
    from cropduster_sim.counters import BoundedCounter
    from cropduster_sim.fence import Fence
    from cropduster_sim.navigator import Navigator
    from cropduster_sim.outputs import Outputs
    from cropduster_sim.params import ParamTable
    from cropduster_sim.physics import Body
    from cropduster_sim.tank import Tank


class VehicleConfigView(Protocol):
    """The configuration the faces read (sim/vehicle.py's VehicleConfig, frozen)."""

    @property
    def boot_s(self) -> float: ...


class StatsView(Protocol):
    """The counters the faces add to."""

    ignored: BoundedCounter


class FaceView(Protocol):
    """What the message builders read of the face (sim/flavour.py's ArduPilot, sim/px4.py's Px4)."""

    autopilot_type: int
    sw_version: int

    def custom_mode(self, v: VehicleView) -> int: ...


class VehicleView(Protocol):
    """The vehicle's state and the calls its face may make (see sim/vehicle.py)."""

    sysid: int
    t: float
    t_boot: float
    mode: int
    armed: bool
    landed: bool
    ekf_ready: bool
    guided_early: bool
    gcs_failsafe: bool
    batt_failsafe: bool
    fence_breached: bool
    last_gcs_hb: float | None
    origin: GeoOrigin
    home: GeoOrigin
    home_ned: tuple[float, float, float]
    params: ParamTable
    body: Body
    nav: Navigator
    outputs: Outputs
    tank: Tank
    battery: Battery
    fence: Fence
    auto: Auto

    @property
    def cfg(self) -> VehicleConfigView: ...
    @property
    def flavour(self) -> FaceView: ...
    @property
    def stats(self) -> StatsView: ...
    @property
    def alt(self) -> float: ...
    @property
    def alt_above_home(self) -> float: ...
    def geodetic(self) -> tuple[float, float, float]: ...
    def prearm_failure(self) -> str: ...
    def set_mode(self, mode: int, reason: str = "") -> bool: ...
    def enter_mode(self, mode: int, reason: str = "") -> None: ...
    def gcs_seen(self) -> None: ...
    def param_changed(self, name: str) -> None: ...
    def broadcast(self, msg: object) -> None: ...
    def text(self, severity: int, s: str) -> None: ...
    def event(self, s: str) -> None: ...


if TYPE_CHECKING:

    class VehicleHost(VehicleView, AutoHost, Protocol):
        """The vehicle as its glue mixins (sim/messages.py, sim/commands.py, sim/failsafes.py)
        see it: the faces' view and AUTO's host in one."""
