"""The spray tank and its pump: litres left and sprayed; flow = the pump's share of full flow x
SIM_PUMP_LPS until it is empty, the share from the pump output's PWM through the mission's flow
calibration when the world gives one (the measured pump the planner's link and record assume),
else linear in the output's SERVOn_MIN..MAX range."""

from __future__ import annotations

from cropduster.record.calibration import FlowCalibration


class Tank:
    """Litres in the tank (``level_l``) and sprayed so far (``sprayed_l``)."""

    def __init__(self, level_l: float = 0.0, calibration: FlowCalibration | None = None) -> None:
        self.level_l = level_l
        self.sprayed_l = 0.0
        self.calibration = calibration  # PWM (us) -> L/min of the pump; None: linear in the range

    def flow_fraction(self, pwm_us: float, linear: float) -> float:
        """The pump's share of full flow at output PWM `pwm_us`: by the calibration (its flow
        over the table's highest), else `linear` (the output's place in SERVOn_MIN..MAX)."""
        cal = self.calibration
        return linear if cal is None else float(cal.flow_l_min(pwm_us)) / cal.max_l_min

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
