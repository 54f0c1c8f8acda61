"""AC_Sprayer: the pump law (ground speed x SPRAY_PUMP_RATE, at least SPRAY_PUMP_MIN, only above
SPRAY_SPEED_MIN) with ArduPilot's on and off delays, updated at 3 Hz; disarming does not stop it.

As on ArduPilot there is no interlock: the sprayer sprays on through an RTL failsafe (ArduPilot
issue #23927) while the ground speed allows; turning the pump off is the planner's job.
"""

from __future__ import annotations

from collections.abc import Mapping

from cropduster_sim.consts import clamp as _clamp

ON_DELAY_S = 0.4  # AC_SPRAYER_DEFAULT_TURN_ON_DELAY (the timer must exceed it)
OFF_DELAY_S = 1.0  # AC_SPRAYER_DEFAULT_SHUT_OFF_DELAY
UPDATE_S = 1.0 / 3.0  # Copter's scheduler runs AC_Sprayer::update at 3 Hz: on after ~0.67 s,
# off ~1.33 s after the speed falls below SPRAY_SPEED_MIN (SITL, two-way cut: 1.4 s)


class Sprayer:
    """The pump fraction AC_Sprayer commands, from SPRAY_* in ``params`` (read every update)."""

    def __init__(
        self, params: Mapping[str, float], on_delay_s: float = ON_DELAY_S, off_delay_s: float = OFF_DELAY_S
    ) -> None:
        self.params = params
        self.on_delay_s = on_delay_s
        self.off_delay_s = off_delay_s
        self.active = False  # DO_SPRAYER on: spraying is allowed
        self.spraying = False
        self.running = False  # on and SPRAY_ENABLE: driving its outputs
        self._speed_t: float | None = None  # when the speed crossed SPRAY_SPEED_MIN
        self._next_t = -1.0  # the next 3 Hz update
        self._frac = 0.0

    def run(self, allowed: bool) -> None:
        """DO_SPRAYER on/off (AC_Sprayer::run): on only permits spraying."""
        self.active = allowed
        if not allowed:
            self.spraying = self.running = False
            self._frac = 0.0

    def update(self, t: float, ground_speed_m_s: float) -> float:
        """The pump fraction (0..1) commanded now (0.0 while off), recomputed at 3 Hz. While it
        is not ``running`` (off, or SPRAY_ENABLE 0) it leaves its outputs alone."""
        if t < self._next_t and self.running == bool(self.active and self.params["SPRAY_ENABLE"]):
            return self._frac
        self._next_t = t + UPDATE_S - 1e-9
        self._frac = self._update(t, ground_speed_m_s)
        return self._frac

    def _update(self, t: float, ground_speed_m_s: float) -> float:
        """AC_Sprayer::update: no arming check (SITL, SPRAY_SPEED_MIN 0: the pump ran on at 50 %
        through a failsafe LAND, touchdown and disarm), only the speed and DO_SPRAYER."""
        p = self.params
        self.running = bool(self.active and p["SPRAY_ENABLE"])
        if not self.running:
            return 0.0
        speed_cm = ground_speed_m_s * 100.0
        should = self.spraying
        if speed_cm >= p["SPRAY_SPEED_MIN"]:
            if not self.spraying:
                if self._speed_t is None:
                    self._speed_t = t
                elif t - self._speed_t > self.on_delay_s:
                    should = True
                    self._speed_t = None
            else:
                self._speed_t = None
        else:
            if self.spraying:
                if self._speed_t is None:
                    self._speed_t = t
                elif t - self._speed_t > self.off_delay_s:
                    should = False
                    self._speed_t = None
            else:
                self._speed_t = None
        self.spraying = should
        if not should:
            return 0.0
        pos = _clamp(max(speed_cm * p["SPRAY_PUMP_RATE"], 100 * p["SPRAY_PUMP_MIN"]), 0.0, 10000.0)
        return pos / 10000.0
