"""The servo outputs 1..16: their PWM, their SERVOn_FUNCTION / MIN / MAX (cached from the
parameters), and the rules of DO_SET_SERVO (ArduPilot's allowed functions).

An output keeps its PWM through RTL, LAND, failsafes and disarm (no interlock, as ArduPilot).
"""

from __future__ import annotations

from cropduster_sim.consts import clamp as _clamp
from cropduster_sim.params import ParamTable

PUMP_FUNCTION, SPINNER_FUNCTION = 22, 23  # SERVOn_FUNCTION of AC_Sprayer's outputs
SERVO_ALLOWED = frozenset({0, 1, 22, 23, 28, *range(51, 67)})  # DO_SET_SERVO may drive these
PWM_MAX_SET = 2200


def pwm(v: float) -> int:
    """A stored PWM parameter as an output can carry it (0..2500 us)."""
    return int(_clamp(v, 0.0, 2500.0))


class Outputs:
    """PWM of outputs 1..16 (``pwm[ch]``; index 0 unused) and the functions assigned to them."""

    def __init__(self, params: ParamTable) -> None:
        self.params = params
        self.refresh()
        self.pwm = [0] * 17
        for ch in range(1, 17):
            self.pwm[ch] = self.ranges[ch][0] if self.functions[ch] else 0
        self.pump = 9  # the output whose PWM is the pump's flow (the world sets the mission's)

    def refresh(self) -> None:
        """Cache SERVOn_FUNCTION/MIN/MAX (read every physics step); after a SERVO* PARAM_SET."""
        p = self.params
        self.functions = [0] + [
            int(p[f"SERVO{c}_FUNCTION"]) if f"SERVO{c}_FUNCTION" in p else 0 for c in range(1, 17)
        ]
        self.ranges = [(1000, 2000)] + [  # stored as sent; used within what a PWM output holds
            (pwm(p[f"SERVO{c}_MIN"]), pwm(p[f"SERVO{c}_MAX"])) if f"SERVO{c}_MIN" in p else (1000, 2000)
            for c in range(1, 17)
        ]
        self.pump_chs = [c for c in range(1, 17) if self.functions[c] == PUMP_FUNCTION]
        self.spinner_chs = [c for c in range(1, 17) if self.functions[c] == SPINNER_FUNCTION]
        self.motor_chs = {c for c in range(1, 17) if 33 <= self.functions[c] <= 40}

    def settable(self, ch: int) -> bool:
        """May DO_SET_SERVO drive output ``ch`` (1..16)? Not a motor or another function's."""
        return self.functions[ch] in SERVO_ALLOWED

    def set(self, ch: int, value_us: int) -> None:
        self.pwm[ch] = max(0, min(value_us, PWM_MAX_SET))

    def set_fraction(self, ch: int, frac: float) -> None:
        """Output ``ch`` at ``frac`` (0..1) of its SERVOn_MIN..MAX range."""
        lo, hi = self.ranges[ch]
        self.pwm[ch] = int(round(lo + frac * (hi - lo)))

    def fraction(self, ch: int) -> float:
        """Where output ``ch`` is within its SERVOn_MIN..MAX range (0..1)."""
        lo, hi = self.ranges[ch]
        return _clamp((self.pwm[ch] - lo) / max(hi - lo, 1.0), 0.0, 1.0)

    def sprayer(self, frac: float | None) -> None:
        """Drive AC_Sprayer's pump and spinner outputs: ``frac`` of the pump range with the
        spinner at SPRAY_SPINNER, or both at their minimum (None)."""
        for ch in self.pump_chs:
            lo, hi = self.ranges[ch]
            self.pwm[ch] = int(round(lo + frac * (hi - lo))) if frac is not None else lo
        for ch in self.spinner_chs:
            self.pwm[ch] = pwm(self.params["SPRAY_SPINNER"]) if frac is not None else self.ranges[ch][0]
