"""The vehicle's sprayer: ArduPilot's AC_Sprayer law, the servo outputs it drives, and the tank.
As on ArduPilot there is no interlock: an output set by DO_SET_SERVO keeps its value through
RTL, LAND, failsafes and disarm, and the sprayer sprays on through an RTL failsafe (ArduPilot
issue #23927) while the ground speed allows. Turning the pump off is the planner's job.

A mixin of sim.vehicle.Vehicle: it reads and writes the vehicle's state (params, servo, tank_l,
mode, failsafe flags, ground speed) and is not used on its own.
"""

from __future__ import annotations

from sim.consts import (
    ACCEPTED,
    FAILED,
    M,
)
from sim.consts import as_int as _i
from sim.consts import clamp as _clamp


class SprayerMixin:
    """AC_Sprayer, pump/spinner outputs, tank and interlock for a Vehicle."""

    def _function(self, ch: int) -> int:
        return self._functions[ch]

    def _refresh_outputs(self) -> None:
        """Cache SERVOn_FUNCTION/MIN/MAX (read every physics step)."""
        p = self.params
        self._functions = [0] + [int(p[f"SERVO{c}_FUNCTION"]) if f"SERVO{c}_FUNCTION" in p
                                 else 0 for c in range(1, 17)]
        self._ranges = [(1000, 2000)] + [  # stored as sent; used within what a PWM output holds
            (_pwm(p[f"SERVO{c}_MIN"]), _pwm(p[f"SERVO{c}_MAX"])) if f"SERVO{c}_MIN" in p
            else (1000, 2000) for c in range(1, 17)]
        self._pump_chs = [c for c in range(1, 17) if self._functions[c] == 22]
        self._spinner_chs = [c for c in range(1, 17) if self._functions[c] == 23]
        self._motor_chs = {c for c in range(1, 17) if 33 <= self._functions[c] <= 40}

    def _c_do_set_servo(self, p, frame, ch) -> int:
        chan, pwm = _i(p[0]), _i(p[1])
        if not 1 <= chan <= 16:
            return FAILED
        fn = self._function(chan)
        if fn not in (0, 1, 22, 23, 28) and not 51 <= fn <= 66:  # ArduPilot's allowed functions
            self.text(M.MAV_SEVERITY_INFO, f"ServoRelayEvent: Channel {chan} is already in use")
            return FAILED
        self.servo[chan] = max(0, min(pwm, 2200))
        return ACCEPTED

    def _c_do_sprayer(self, p, frame, ch) -> int:
        if not self.params["SPRAY_ENABLE"]:
            return FAILED
        self.set_sprayer(p[0] >= 0.5)
        return ACCEPTED

    def set_sprayer(self, on: bool) -> None:
        """Sprayer on/off (DO_SPRAYER): on only permits spraying (AC_Sprayer::run)."""
        self.sprayer_active = on
        if not on:
            self._sprayer_outputs(False)
            self.spraying = False

    def _sprayer(self, dt: float) -> None:
        """ArduPilot's AC_Sprayer: pump = speed x SPRAY_PUMP_RATE, on/off delays, then the tank."""
        p = self.params.values  # plain dict: hot path
        if self.sprayer_active and p["SPRAY_ENABLE"]:
            speed_cm = self.ground_speed * 100.0
            should = self.spraying
            if not self.armed:
                should = False
            elif speed_cm >= p["SPRAY_SPEED_MIN"]:
                if not self.spraying:
                    if self.spray_speed_t is None:
                        self.spray_speed_t = self.t
                    elif self.t - self.spray_speed_t >= 0.4:
                        should = True
                        self.spray_speed_t = None
                else:
                    self.spray_speed_t = None
            else:
                if self.spraying:
                    if self.spray_speed_t is None:
                        self.spray_speed_t = self.t
                    elif self.t - self.spray_speed_t >= 1.0:
                        should = False
                        self.spray_speed_t = None
                else:
                    self.spray_speed_t = None
            self.spraying = should
            if should:
                pos = _clamp(max(speed_cm * p["SPRAY_PUMP_RATE"], 100 * p["SPRAY_PUMP_MIN"]),
                             0.0, 10000.0)
                self._sprayer_outputs(True, pos / 10000.0)
            else:
                self._sprayer_outputs(False)
        # flow from the PWM of the pump's output (the mission's vehicles.pump_servo), whatever
        # function that output has: DO_SET_SERVO on a plain output or the sprayer's pump
        ch = self.pump_servo
        lo, hi = self._ranges[ch]
        frac = _clamp((self.servo[ch] - lo) / max(hi - lo, 1.0), 0.0, 1.0)
        if self.tank_l <= 0.0:
            frac = 0.0
        self.spray_fraction = frac
        if frac > 0.0:
            used = min(self.tank_l, frac * self.params.used["SIM_PUMP_LPS"] * dt)
            self.tank_l -= used
            self.sprayed_l += used
            if self.tank_l <= 1e-9:
                self.tank_l = 0.0
                self.spray_fraction = 0.0
                self.text(M.MAV_SEVERITY_WARNING, "Sprayer: tank empty")  # the pump runs dry

    def _sprayer_outputs(self, on: bool, frac: float = 0.0) -> None:
        for ch in self._pump_chs:
            lo, hi = self._ranges[ch]
            self.servo[ch] = int(round(lo + frac * (hi - lo))) if on else lo
        for ch in self._spinner_chs:
            self.servo[ch] = _pwm(self.params["SPRAY_SPINNER"]) if on else self._ranges[ch][0]


def _pwm(v: float) -> int:
    """A stored PWM parameter as an output can carry it (0..2500 us)."""
    return int(_clamp(v, 0.0, 2500.0))
