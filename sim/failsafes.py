"""The vehicle's failsafe responses, checked every physics step: the GCS failsafe (no GCS
heartbeat for FS_GCS_TIMEOUT), the battery failsafe and the fence breach, each with the action
its parameter names (FS_GCS_ENABLE, BATT_FS_LOW_ACT, FENCE_ACTION), as ArduCopter 4.7.

A mixin of sim/vehicle.py's Vehicle."""

from __future__ import annotations

from typing import TYPE_CHECKING

from cropduster_sim.consts import AUTO, BRAKE, LAND, RTL, M, Mode
from cropduster_sim.fence import FENCE_GIVE_UP_M

if TYPE_CHECKING:
    from collections.abc import Callable

    from cropduster_sim.auto import Auto
    from cropduster_sim.battery import Battery
    from cropduster_sim.fence import Fence
    from cropduster_sim.params import ParamTable
    from cropduster_sim.physics import Body

LAND_PAUSE_S = 4.0  # a failsafe LAND waits this long before descending (LAND_WITH_DELAY_MS)
# failsafe actions (SmartRTL is not modelled: its "or" fallback is used; DO_LAND_START -> RTL)
FS_ACTION = {1: RTL, 2: RTL, 3: RTL, 4: LAND, 5: LAND, 6: RTL, 7: BRAKE}  # FS_GCS_ENABLE
BATT_ACTION = {1: LAND, 2: RTL, 3: RTL, 4: LAND, 6: RTL, 7: BRAKE}  # BATT_FS_LOW_ACT (5: off)


class FailsafeResponses:
    """The GCS, battery and fence failsafes and the mode each one switches to."""

    # what the failsafes read and call on the vehicle (sim/vehicle.py)
    t: float
    mode: Mode
    armed: bool
    landed: bool
    last_gcs_hb: float | None
    gcs_failsafe: bool
    batt_failsafe: bool
    fence_breached: bool
    land_pause_until: float
    params: ParamTable
    body: Body
    battery: Battery
    fence: Fence
    auto: Auto
    set_mode: Callable[..., bool]
    disarm: Callable[..., int]
    text: Callable[[int, str], None]
    event: Callable[[str], None]
    where: Callable[[], str]

    def _failsafes(self) -> None:
        p = self.params.values  # plain dict: hot path
        # GCS failsafe
        fs = int(p["FS_GCS_ENABLE"])
        if (
            fs
            and self.armed
            and self.last_gcs_hb is not None
            and not self.gcs_failsafe
            and self.t - self.last_gcs_hb > p["FS_GCS_TIMEOUT"]
        ):
            self.gcs_failsafe = True
            self.event(f"gcs failsafe at {self.where()}")
            self.text(M.MAV_SEVERITY_WARNING, "GCS Failsafe")  # severity 4, as SITL
            if self.landed:
                self.disarm(why="gcs failsafe")
            elif fs == 2 and self.mode == AUTO and self.auto.running:
                pass  # 2: continue the mission in AUTO
            else:
                self._failsafe_mode(FS_ACTION.get(fs, RTL), "gcs failsafe")
        # battery failsafe
        if not self.batt_failsafe and self.battery.low():
            self.batt_failsafe = True
            self.text(
                M.MAV_SEVERITY_CRITICAL,
                f"Battery 1 is low {self.battery.voltage():.2f}V used {self.battery.consumed_mah:.0f} mAh",
            )
            act = int(p["BATT_FS_LOW_ACT"])
            if act == 5 and self.armed:  # 5: terminate (motors off)
                self.disarm(force=True, why="battery failsafe terminate")
            elif act and self.armed and not self.landed:
                self._failsafe_mode(BATT_ACTION.get(act, RTL), "battery failsafe")
        # fence: a breach triggers FENCE_ACTION once; it clears when back inside (as AC_Fence)
        fence = self.fence
        if self.armed and fence.enabled():
            pos = self.body.position
            why = fence.breach(pos)
            if not why:
                if self.fence_breached:
                    self.fence_breached = False
                    self.event("fence breach cleared")
            elif not self.landed and not self.fence_breached:
                self.fence_breached = True
                self.event(f"fence breach {why} at {self.where()}")
                self.text(M.MAV_SEVERITY_CRITICAL, f"Fence Breach: {why}")
                act = int(p["FENCE_ACTION"])
                if act in (1, 3, 4, 6) and fence.breach_distance(pos) > FENCE_GIVE_UP_M:
                    act = 2  # Copter::fence_check: too far outside to come back -> LAND
                if act and not self.set_mode(
                    LAND if act == 2 else BRAKE if act == 4 else RTL, "fence breach"
                ):
                    self.set_mode(LAND, "fence breach")

    def _failsafe_mode(self, mode: Mode, reason: str) -> None:
        """A failsafe's mode, or LAND if it is refused; a failsafe LAND first holds its height
        for LAND_PAUSE_S (Copter's set_mode_land_with_pause) while it brakes."""
        was = self.mode
        if not self.set_mode(mode, reason):
            self.set_mode(LAND, reason)
        if self.mode == LAND and was != LAND:
            self.land_pause_until = self.t + LAND_PAUSE_S
