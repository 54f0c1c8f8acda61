"""The spray tank: litres left and sprayed; flow = pump fraction x SIM_PUMP_LPS until it is empty."""

from __future__ import annotations


class Tank:
    """Litres in the tank (``level_l``) and sprayed so far (``sprayed_l``)."""

    def __init__(self, level_l: float = 0.0) -> None:
        self.level_l = level_l
        self.sprayed_l = 0.0

    def fill(self, level_l: float) -> None:
        self.level_l = level_l

    def draw(self, fraction: float, litres_per_s: float, dt: float) -> tuple[float, bool]:
        """Spray ``fraction`` of full flow for ``dt`` s: (the fraction that flowed, whether the
        tank ran dry in this step). An empty tank gives no flow."""
        if self.level_l <= 0.0:
            return 0.0, False
        if fraction <= 0.0:
            return fraction, False
        used = min(self.level_l, fraction * litres_per_s * dt)
        self.level_l -= used
        self.sprayed_l += used
        if self.level_l <= 1e-9:
            self.level_l = 0.0
            return 0.0, True
        return fraction, False
