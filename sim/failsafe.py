"""The vehicle's failsafes: GCS heartbeat loss (FS_GCS_*), low battery (BATT_*), fence breach
(FENCE_ACTION), mapped to modes as ArduCopter 4.x does; plus the battery model they watch.

A mixin of sim.vehicle.Vehicle (reads and changes its state; not used on its own).
"""

from __future__ import annotations

from sim.consts import AUTO, BRAKE, LAND, RTL, M
from sim.consts import clamp as _clamp
from sim.fence import FENCE_GIVE_UP_M

# failsafe actions (SmartRTL is not modelled: its "or" fallback is used; DO_LAND_START -> RTL)
FS_ACTION = {1: RTL, 2: RTL, 3: RTL, 4: LAND, 5: LAND, 6: RTL, 7: BRAKE}  # FS_GCS_ENABLE
BATT_ACTION = {1: LAND, 2: RTL, 3: RTL, 4: LAND, 6: RTL, 7: BRAKE}  # BATT_FS_LOW_ACT (5: off)


class FailsafeMixin:
    """GCS, battery and fence failsafes of a Vehicle."""

    def _failsafes(self) -> None:
        p = self.params.values  # plain dict: hot path
        # GCS failsafe
        fs = int(p["FS_GCS_ENABLE"])
        if fs and self.armed and self.last_gcs_hb is not None and not self.gcs_failsafe and \
                self.t - self.last_gcs_hb > p["FS_GCS_TIMEOUT"]:
            self.gcs_failsafe = True
            self.event(f"gcs failsafe at {self._where()}")
            self.text(M.MAV_SEVERITY_WARNING, "GCS Failsafe")  # severity 4, as SITL
            if self.landed:
                self.disarm(why="gcs failsafe")
            elif fs == 2 and self.mode == AUTO and self.auto_running:
                pass  # 2: continue the mission in AUTO
            elif not self.set_mode(FS_ACTION.get(fs, RTL), "gcs failsafe"):
                self.set_mode(LAND, "gcs failsafe")
        # battery failsafe
        low = p["BATT_LOW_MAH"]
        cap = p["BATT_CAPACITY"]  # AP_BattMonitor: no capacity failsafe without a capacity
        if low > 0 and cap > 0 and not self.batt_failsafe and cap - self.consumed_mah < low:
            self.batt_failsafe = True
            self.text(M.MAV_SEVERITY_CRITICAL,
                      f"Battery 1 is low {self._voltage():.2f}V used {self.consumed_mah:.0f} mAh")
            act = int(p["BATT_FS_LOW_ACT"])
            if act == 5 and self.armed:  # 5: terminate (motors off)
                self.disarm(force=True, why="battery failsafe terminate")
            elif act and self.armed and not self.landed and \
                    not self.set_mode(BATT_ACTION.get(act, RTL), "battery failsafe"):
                self.set_mode(LAND, "battery failsafe")
        # fence: a breach triggers FENCE_ACTION once; it clears when back inside (as AC_Fence)
        if self._fence_enabled() and self.armed:
            why = self._fence_breach_reason()
            if not why:
                if self.fence_breached:
                    self.fence_breached = False
                    self.event("fence breach cleared")
            elif not self.landed and not self.fence_breached:
                self.fence_breached = True
                self.event(f"fence breach {why} at {self._where()}")
                self.text(M.MAV_SEVERITY_CRITICAL, f"Fence Breach: {why}")
                act = int(p["FENCE_ACTION"])
                if act in (1, 3, 4, 6) and self._fence_breach_distance() > FENCE_GIVE_UP_M:
                    act = 2  # Copter::fence_check: too far outside to come back -> LAND
                if act and not self.set_mode(LAND if act == 2 else BRAKE if act == 4 else RTL,
                                             "fence breach"):
                    self.set_mode(LAND, "fence breach")

    def _battery(self, dt: float) -> None:
        if not self.armed:
            return
        amps = 2.0 if self.landed else 20.0 + 10.0 * (self.ground_speed / 10.0)
        self.consumed_mah += amps * dt / 3.6

    def _voltage(self) -> float:
        cap = max(self.params["BATT_CAPACITY"], 1.0)
        frac = _clamp(1.0 - self.consumed_mah / cap, 0.0, 1.0)
        return 14.0 + 2.8 * frac
