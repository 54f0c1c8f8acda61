"""Gate: no spraying in too much wind, and none whose drift would reach a no-spray zone or leave
the field.

Above the wind limit (the stricter of `product.max_wind_m_s` and `vehicles.max_wind_m_s`), judged
on the strongest measured source (Observations.wind_peak_m_s) when stronger than the aim's, every
pump is cut until the wind falls below the limit less `weather.hysteresis_m_s` (so a wind at the
limit does not toggle the pumps each tick). Below it, with compensation, a drone may spray only
where its deposit's disc (moved by the predicted drift, grown by the turbulence's scatter) is
inside the field and clear of every no-spray zone by the fence's margin: the margins grow by the
drift on their downwind side. Each cut is an Intervention ("wind_limit", "drift_no_spray",
"drift_off_field"); the safety layer's own gate (cropduster.safety.SprayGate) still applies after.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from cropduster.controller_io import Commands, Intervention, Observations
from cropduster.safety import Geofence
from cropduster.weather.aim import WindAim
from cropduster.weather.spec import WeatherSpec

__all__ = ["WindGate"]


class WindGate:
    """The wind's cut of one tick's spray rates (see the module doc); holds the limit's state."""

    def __init__(self, weather: WeatherSpec, fence: Geofence, footprint_radius_m: float) -> None:
        self.weather = weather
        self.fence = fence
        self.radius_m = float(footprint_radius_m)
        self.limit = weather.max_wind_m_s
        self.resume = None if self.limit is None else max(0.0, self.limit - weather.hysteresis_m_s)
        self.closed = False  # the wind limit holds the pumps off

    def over_limit(self, speed_m_s: float) -> bool:
        """Update and return the limit's state for the wind `speed_m_s` (with hysteresis)."""
        if self.limit is None or self.resume is None:
            return False
        if speed_m_s > self.limit:
            self.closed = True
        elif speed_m_s <= self.resume:
            self.closed = False
        return self.closed

    def apply(self, cmd: Commands, obs: Observations, aim: WindAim) -> Commands:
        """`cmd` with the rates the wind forbids set to zero, each cut an intervention."""
        rates = np.array(cmd.rates, dtype=float).reshape(-1)
        notes: list[Intervention] = []
        speed = aim.speed_m_s
        if obs.wind_peak_m_s is not None:  # the limit holds on the strongest source (aim.peak_wind)
            speed = max(speed, float(obs.wind_peak_m_s))
        if self.over_limit(speed):
            detail = f"wind {speed:.2f} m/s above {self.limit:g} m/s"
            notes = [Intervention("wind_limit", int(i), detail) for i in np.flatnonzero(rates > 0)]
            rates[:] = 0.0
        elif aim.compensate and aim.speed_m_s > 0 and np.any(rates > 0):
            landing = aim.landing(obs.positions_m)
            _, r = aim.model.landing(np.zeros(2), self.radius_m, aim.wind_m_s, self.weather.turbulence)
            drift = f"{float(np.hypot(*aim.offset_m)):.3g} m downwind"
            clear = self.fence.footprint_clear(landing, r)
            inside = self.fence.footprint_inside(landing, r) & self.fence.contains(landing)
            for i in np.flatnonzero(rates > 0):
                why = "drift_no_spray" if not clear[i] else "drift_off_field" if not inside[i] else ""
                if why:
                    notes.append(Intervention(why, int(i), drift))
                    rates[i] = 0.0
        if not notes:
            return replace(cmd, wind=aim.summary())
        return replace(cmd, rates=rates, interventions=(*cmd.interventions, *notes), wind=aim.summary())
