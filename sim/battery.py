"""The battery: mAh drawn (hover and forward-flight current), voltage and remaining percentage as
AP_BattMonitor reports them, and the BATT_LOW_MAH test of the low-battery failsafe."""

from __future__ import annotations

from collections.abc import Mapping

from cropduster_sim.consts import clamp as _clamp

LANDED_A, HOVER_A, PER_10_M_S_A = 2.0, 20.0, 10.0  # current drawn, amps


class Battery:
    """Charge used (``consumed_mah``) against BATT_CAPACITY in ``params``."""

    def __init__(self, params: Mapping[str, float]) -> None:
        self.params = params
        self.consumed_mah = 0.0

    def update(self, dt: float, landed: bool, ground_speed_m_s: float) -> None:
        """Draw current for ``dt`` s while armed."""
        amps = LANDED_A if landed else HOVER_A + PER_10_M_S_A * (ground_speed_m_s / 10.0)
        self.consumed_mah += amps * dt / 3.6

    def low(self) -> bool:
        """BATT_LOW_MAH left or less (AP_BattMonitor: no capacity failsafe without a capacity)."""
        p = self.params
        low, cap = p["BATT_LOW_MAH"], p["BATT_CAPACITY"]
        return low > 0 and cap > 0 and cap - self.consumed_mah < low

    def voltage(self) -> float:
        cap = max(self.params["BATT_CAPACITY"], 1.0)
        frac = _clamp(1.0 - self.consumed_mah / cap, 0.0, 1.0)
        return 14.0 + 2.8 * frac

    @staticmethod
    def amps(armed: bool, landed: bool) -> float:
        return 0.0 if not armed else LANDED_A if landed else HOVER_A

    def remaining_pct(self) -> float:
        cap = self.params["BATT_CAPACITY"]
        if cap <= 0:
            return -1.0  # unknown, as AP_BattMonitor reports without a capacity
        return _clamp(100.0 * (1.0 - self.consumed_mah / cap), 0.0, 100.0)
