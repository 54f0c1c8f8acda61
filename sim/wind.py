"""The emulator's wind: SITL's SIM_WIND_SPD / SIM_WIND_DIR (the speed, and where it blows from,
degrees clockwise from north) with the emulator's own SIM_WIND_N / SIM_WIND_E (the air's velocity
north and east) added, reported as ArduCopter reports its estimate: WIND (168), the direction it
blows from and the speed (docs/autopilot-notes.md "Wind estimate (WIND)").

As SITL's (libraries/SITL: the wind slewed by SIM_WIND_TC, turbulence SIM_WIND_TURB), the air a
vehicle flies in follows a change of those parameters as a first-order lag of time constant
SIM_WIND_TC (default 5 s, at least 0.1 s; the emulator lags the wind's vector), and while it is
airborne SIM_WIND_TURB adds turbulence: a horizontal velocity whose RMS magnitude is SIM_WIND_TURB
m/s, its north and east parts independent Ornstein-Uhlenbeck processes of correlation time
TURB_TC_S (SITL's 0.98 IIR filter at its 1200 Hz physics step: 1 / (1200 ln(1 / 0.98)) s). SITL
also blows turbulence vertically and scales the wind with height (SIM_WIND_T): not modelled.
WIND carries the lagged mean, the turbulence averaged out as an estimator would. The PX4 flavour
sends WIND_COV (231) instead, as PX4 SITL does: only while EKF2's wind states run, i.e. with
drag fusion on (EKF2_DRAG_CTRL = 1; without it PX4 publishes no wind estimate) and the vehicle
airborne, unasked at 10 Hz (docs/autopilot-notes.md "PX4 wind estimate (WIND_COV)").

The mission's weather sets SIM_WIND_SPD / SIM_WIND_DIR and SIM_WIND_TURB (its turbulence
intensity x the speed) on every vehicle at start, and a CSV series again at every world update,
so the emulated wind follows the series over time (`follow_mission_wind`).
"""

from __future__ import annotations

import math
import random
import weakref
from collections.abc import Iterable
from typing import TYPE_CHECKING

from cropduster.weather.spec import WeatherSpec
from cropduster.weather.wind import WindSeries
from cropduster_sim.consts import M

if TYPE_CHECKING:
    from cropduster_sim.params import ParamTable
    from cropduster_sim.view import VehicleView

__all__ = [
    "TURB_TC_S",
    "Air",
    "air_at",
    "air_velocity_ne",
    "follow_mission_wind",
    "set_mission_wind",
    "wind",
    "wind_cov",
]

TURB_TC_S = 1.0 / (1200.0 * math.log(1.0 / 0.98))  # 0.0413 s
MIN_TC_S = 0.1  # SITL's floor of SIM_WIND_TC
# WIND_COV's var_horiz (m^2/s^2): PX4 SITL's after a minute of drag fusion in flight (0.12-0.13;
# it starts at 2.0 and falls); the emulator's estimate has no error, so it sends the settled one
PX4_WIND_VAR = 0.13


def _get(params: ParamTable, name: str, default: float) -> float:
    """The value as the vehicle uses it (ParamTable.used, constrained), else as stored."""
    return float(params.used.get(name, params[name])) if name in params else default


def air_velocity_ne(params: ParamTable) -> tuple[float, float]:
    """The mean air velocity (m/s north, east) the vehicle's parameters set (before the lag)."""
    spd, frm = _get(params, "SIM_WIND_SPD", 0.0), math.radians(_get(params, "SIM_WIND_DIR", 0.0))
    return _get(params, "SIM_WIND_N", 0.0) - spd * math.cos(frm), _get(
        params, "SIM_WIND_E", 0.0
    ) - spd * math.sin(frm)


class Air:
    """One vehicle's air: the mean wind lagged by SIM_WIND_TC and the turbulence (module doc).
    The lag runs on the vehicle's clock, advanced by each physics step in flight and by each
    WIND (on the ground a change of the parameters counts from the advance before it)."""

    def __init__(self, params: ParamTable, seed: int = 0, t_s: float = 0.0) -> None:
        self.params = params
        self.mean_ne = air_velocity_ne(params)  # the wind blows from the start
        self.t_s = float(t_s)
        self.turb_ne = (0.0, 0.0)
        self.rng = random.Random(seed)

    def advance(self, t_s: float) -> tuple[float, float]:
        """The lagged mean air velocity (m/s north, east) at vehicle time `t_s`."""
        dt = float(t_s) - self.t_s
        if dt > 0.0:
            tn, te = air_velocity_ne(self.params)
            tc = max(_get(self.params, "SIM_WIND_TC", MIN_TC_S), MIN_TC_S)
            k = 1.0 - math.exp(-dt / tc)
            mn, me = self.mean_ne
            self.mean_ne = (mn + (tn - mn) * k, me + (te - me) * k)
            self.t_s = float(t_s)
        return self.mean_ne

    def step(self, t_s: float, dt: float, airborne: bool = True) -> tuple[float, float]:
        """The physics step of `dt` s ending at vehicle time `t_s`: the air velocity (m/s north,
        east) the airframe flies in, the lagged mean plus the turbulence (none on the ground)."""
        mn, me = self.advance(t_s)
        sigma = max(_get(self.params, "SIM_WIND_TURB", 0.0), 0.0) / math.sqrt(2.0)  # per axis
        if sigma > 0.0 and airborne and dt > 0.0:
            a = math.exp(-dt / TURB_TC_S)
            s = sigma * math.sqrt(1.0 - a * a)
            gn, ge = self.turb_ne
            self.turb_ne = (a * gn + s * self.rng.gauss(0.0, 1.0), a * ge + s * self.rng.gauss(0.0, 1.0))
        else:
            self.turb_ne = (0.0, 0.0)
        return mn + self.turb_ne[0], me + self.turb_ne[1]


_AIR: weakref.WeakKeyDictionary[ParamTable, Air] = weakref.WeakKeyDictionary()  # each vehicle's


def _air(v: VehicleView) -> Air:
    """The Air of vehicle `v` (made at first use at its time, seeded by its sysid)."""
    air = _AIR.get(v.params)
    if air is None:
        air = _AIR[v.params] = Air(v.params, int(v.sysid), float(v.t))
    return air


def air_at(v: VehicleView, dt: float, airborne: bool = True, felt: bool = True) -> tuple[float, float]:
    """One physics step of vehicle `v`'s air (Air.step, seeded by its sysid; the lag runs on the
    ground too): the air velocity (m/s north, east) its airframe feels, (0, 0) when not `felt`."""
    out = _air(v).step(float(v.t), dt, airborne)
    return out if felt else (0.0, 0.0)


def wind(v: VehicleView) -> object:
    """WIND (168): direction the wind blows from (deg, 0..360), speed (m/s), vertical speed 0."""
    n, e = _air(v).advance(float(v.t))
    speed = math.hypot(n, e)
    frm = math.degrees(math.atan2(-e, -n)) % 360.0 if speed > 0 else 0.0
    return M.MAVLink_wind_message(frm, speed, 0.0)


def wind_cov(v: VehicleView) -> object | None:
    """WIND_COV (231) of a PX4 vehicle whose EKF2 estimates the wind (drag fusion on, airborne):
    the air's velocity north / east (m/s, the lagged mean), None otherwise (nothing sent)."""
    px4 = getattr(v.flavour, "px4", None)
    if px4 is None or "EKF2_DRAG_CTRL" not in px4 or not px4["EKF2_DRAG_CTRL"] or not v.armed or v.landed:
        return None
    n, e = _air(v).advance(float(v.t))
    t_us = int(max(v.t - v.t_boot, 0.0) * 1e6)
    return M.MAVLink_wind_cov_message(t_us, n, e, 0.0, PX4_WIND_VAR, 0.0, math.nan, 0.0, 0.0)


def _set(tables: Iterable[ParamTable], weather: WeatherSpec, t_s: float) -> None:
    """SIM_WIND_SPD / SIM_WIND_DIR / SIM_WIND_TURB of each vehicle from the weather at `t_s`."""
    speed, frm = weather.wind.at(t_s)
    for p in tables:
        if "SIM_WIND_SPD" in p:
            p.set("SIM_WIND_SPD", speed)
            p.set("SIM_WIND_DIR", frm)
        if "SIM_WIND_TURB" in p:
            p.set("SIM_WIND_TURB", weather.turbulence * speed)


def set_mission_wind(tables: Iterable[ParamTable], weather: WeatherSpec) -> None:
    """The vehicles' wind parameters from the mission's wind at mission time 0."""
    _set(tables, weather, 0.0)


def follow_mission_wind(tables: Iterable[ParamTable], weather: WeatherSpec, t_s: float) -> None:
    """A CSV series' wind at mission time `t_s` (a steady wind is set once, at start, so a
    PARAM_SET of the wind holds)."""
    if isinstance(weather.wind, WindSeries):
        _set(tables, weather, t_s)
