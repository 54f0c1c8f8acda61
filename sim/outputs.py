"""The servo outputs 1..16: their PWM, their SERVOn_FUNCTION / MIN / MAX (cached from the
parameters), and the rules of DO_SET_SERVO (ArduPilot's allowed functions).

An output keeps its PWM through RTL, LAND, failsafes and disarm (no interlock, as ArduPilot).
A script's override (SRV_Channels:set_output_pwm_chan_timeout, `override`) shows its PWM until
it lapses and meanwhile DO_SET_SERVO and AC_Sprayer do not move the output; once it lapses
AC_Sprayer drives its outputs again, and an output without a function keeps the override's PWM
until the next DO_SET_SERVO (measured on ArduCopter 4.7 SITL, docs/autopilot-notes.md#lua-scripting).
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
        self.held: dict[int, float] = {}  # output -> vehicle time (s) a script's override lasts to
        self.now = 0.0  # vehicle time (s) of the last physics step: when overrides are judged

    def override(self, ch: int, pwm_us: int, until_s: float) -> None:
        """A script holds output ``ch`` (1..16) at ``pwm_us`` until vehicle time ``until_s``."""
        self.held[ch] = until_s
        self.pwm[ch] = max(0, min(pwm_us, 2500))

    def overridden(self, ch: int) -> bool:
        """Is output ``ch`` held by a script's override now?"""
        until = self.held.get(ch)
        return until is not None and self.now <= until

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
        """DO_SET_SERVO's PWM on output ``ch`` (ignored while a script overrides it)."""
        if not self.overridden(ch):
            self.pwm[ch] = max(0, min(value_us, PWM_MAX_SET))

    def set_fraction(self, ch: int, frac: float) -> None:
        """Output ``ch`` at ``frac`` (0..1) of its SERVOn_MIN..MAX range."""
        if self.overridden(ch):
            return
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
            if self.overridden(ch):
                continue
            lo, hi = self.ranges[ch]
            self.pwm[ch] = int(round(lo + frac * (hi - lo))) if frac is not None else lo
        for ch in self.spinner_chs:
            if self.overridden(ch):
                continue
            self.pwm[ch] = pwm(self.params["SPRAY_SPINNER"]) if frac is not None else self.ranges[ch][0]
