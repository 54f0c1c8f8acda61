"""The vehicle's sprayer: ArduPilot's AC_Sprayer law, the servo outputs it drives, the tank, and
the spray interlock (no spraying in RTL/LAND, in a failsafe or with an empty tank).

A mixin of sim.vehicle.Vehicle: it reads and writes the vehicle's state (params, servo, tank_l,
mode, failsafe flags, ground speed) and is not used on its own.
"""

from __future__ import annotations

from sim.consts import (
    ACCEPTED,
    AUTO,
    FAILED,
    LAND,
    MODE_NAMES,
    RTL,
    TEMP_REJECTED,
    M,
)
from sim.consts import as_int as _i
from sim.consts import clamp as _clamp
from sim.params import at_use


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
        if fn in (22, 23) and pwm > self._ranges[chan][0] and not self._spray_allowed():
            return TEMP_REJECTED
        self.servo[chan] = max(0, min(pwm, 2200))
        return ACCEPTED

    def _c_do_sprayer(self, p, frame, ch) -> int:
        if not self.params["SPRAY_ENABLE"]:
            return FAILED
        return ACCEPTED if self.set_sprayer(p[0] >= 0.5) else TEMP_REJECTED

    def set_sprayer(self, on: bool) -> bool:
        """Sprayer on/off (DO_SPRAYER); False when spraying is locked out (see _spray_lock)."""
        if on and not self._spray_allowed():
            return False
        self.sprayer_active = on
        if not on:
            self._sprayer_outputs(False)
            self.spraying = False
        return True

    def _spray_lock(self) -> str:
        """Why spraying may not run now ('' when it may): RTL/LAND (or an AUTO return/land),
        any failsafe or fence breach, an empty tank. A deviation: ArduPilot keeps spraying."""
        if self.tank_l <= 0.0:
            return "tank empty"
        if self.gcs_failsafe or self.batt_failsafe or self.fence_breached:
            return "failsafe"
        if self.mode in (RTL, LAND):
            return MODE_NAMES[self.mode]
        it = self.auto_item
        if self.mode == AUTO and self.auto_running and it is not None and it.command in (
                M.MAV_CMD_NAV_LAND, M.MAV_CMD_NAV_RETURN_TO_LAUNCH):
            return "landing"
        return ""

    def _spray_allowed(self) -> bool:
        """Check the interlock; when locked, say why in a STATUSTEXT."""
        why = self._spray_lock()
        if why:
            self.text(M.MAV_SEVERITY_WARNING, f"Sprayer: refused, {why}")
        return not why

    def _sprayer(self, dt: float) -> None:
        """ArduPilot's AC_Sprayer: pump = speed x SPRAY_PUMP_RATE, on/off delays, then the tank."""
        p = self.params.values  # plain dict: hot path
        if (self.sprayer_active or any(self.servo[c] > self._ranges[c][0]
                                       for c in self._pump_chs)) and self._spray_lock():
            self._spray_off()  # interlock: nothing re-enables the pump while locked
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
        # flow from the pump output's PWM
        frac = 0.0
        for ch in self._pump_chs:
            lo, hi = self._ranges[ch]
            frac = max(frac, _clamp((self.servo[ch] - lo) / max(hi - lo, 1.0), 0.0, 1.0))
        if self.tank_l <= 0.0:
            frac = 0.0
        self.spray_fraction = frac
        if frac > 0.0:
            used = min(self.tank_l, frac * at_use(p, "SIM_PUMP_LPS") * dt)
            self.tank_l -= used
            self.sprayed_l += used
            if self.tank_l <= 1e-9:
                self.tank_l = 0.0
                self.text(M.MAV_SEVERITY_WARNING, "Sprayer: tank empty")
                self._spray_off()

    def _sprayer_outputs(self, on: bool, frac: float = 0.0) -> None:
        for ch in self._pump_chs:
            lo, hi = self._ranges[ch]
            self.servo[ch] = int(round(lo + frac * (hi - lo))) if on else lo
        for ch in self._spinner_chs:
            self.servo[ch] = _pwm(self.params["SPRAY_SPINNER"]) if on else self._ranges[ch][0]

    def _spray_off(self) -> None:
        """Stop all spraying: the sprayer and any pump output set by DO_SET_SERVO."""
        was = self.sprayer_active or self.spray_fraction > 0
        self.sprayer_active = False
        self.spraying = False
        self._sprayer_outputs(False)
        self.spray_fraction = 0.0
        if was:
            self.event("spray off")


def _pwm(v: float) -> int:
    """A stored PWM parameter as an output can carry it (0..2500 us)."""
    return int(_clamp(v, 0.0, 2500.0))
