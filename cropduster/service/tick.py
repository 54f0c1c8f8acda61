"""The controller tick's two ends on the team: the observations it reads from the links (and our
view of each tank), and the commands it hands to the drones.

A drone counts as linked only once it flies under our control (before that it is outside the
coverage); its telemetry time is the link's last message on the mission clock. The planner
keeps each tank's level itself: the acknowledged pump fraction x vehicles.spray_max_rate over
the mission time since the last tick on the mission clock (a planner ticking late, behind its
clock, charges what the pump sprayed meanwhile, not one period), emptied at once by the
vehicle's "tank empty" text, full again after vehicles.refill_s + REFILL_MARGIN_S landed and
disarmed at its station (`refill.station_m`, default its home), when the emulator's crew has
refilled it; with `fly --refill-confirm`, only once the crew confirms it
(cropduster.service.crew_confirm).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from cropduster.config import Mission
from cropduster.config.refill import station_points
from cropduster.controller_io import Commands, EventKind, Observations
from cropduster.link.vehicle import Setpoint
from cropduster.sensors import Reading, ReadingBatch
from cropduster.service.clocks import MissionClock
from cropduster.service.crew_confirm import CrewConfirm
from cropduster.service.drone import Drone
from cropduster.service.watchdog import PumpWatchdog
from cropduster.weather.aim import peak_wind, planner_wind, team_wind
from cropduster.weather.stations import StationWinds

__all__ = ["HOME_RADIUS_M", "REFILL_MARGIN_S", "TeamTick", "relaunch"]

HOME_RADIUS_M = 3.0  # landed this near its station (its home by default), a drone can be refilled
REFILL_MARGIN_S = 2.0  # counted full this long after refill_s: the crew's clock is not ours


class TeamTick:
    """Observations from, and commands to, the team at one tick of `period_s` mission seconds."""

    def __init__(
        self, mission: Mission, period_s: float, watchdog: PumpWatchdog, confirm: bool | CrewConfirm = False
    ) -> None:
        v = mission.vehicles
        # the crew confirms each refill (True: on stdin); False: full after refill_due_s landed
        self.confirm = CrewConfirm.stdin() if confirm is True else (confirm or None)
        self._confirmed: set[int] = set()
        self._charged_at: float | None = None  # mission clock of the last tank charge
        self.period_s = float(period_s)
        self.watchdog = watchdog
        self.full = float(v.payload)
        self.alt_m = float(v.altitude_m)
        self.max_rate = float(v.spray_max_rate)
        self.refill_due_s = float(v.refill_s) + REFILL_MARGIN_S
        self.ts = float(mission.field.time_scale_s)
        self.station_m = station_points(mission.refill, np.asarray(v.initial_m, dtype=float))

    def observe(
        self,
        t_s: float,
        readings: Sequence[Reading] | ReadingBatch,
        drones: Sequence[Drone],
        clock: MissionClock,
        stuck: set[int],
        stations: StationWinds | None = None,
    ) -> Observations:
        """The team at t_s; a drone in `stuck` (not progressing) is out of the coverage as if
        unheard. The wind: the weather `stations`' when fresh, else the drones' WIND."""
        n = len(drones)
        pos = np.zeros((n, 2))
        vel = np.zeros((n, 2))
        pay = np.zeros(n)
        seen = np.full(n, -math.inf)
        landed = np.zeros(n, dtype=bool)
        self._confirmed = self.confirm.confirmed(t_s) if self.confirm is not None else set()
        now = clock.now()  # the pumps ran on the clock since the last charge, however late we tick
        dt_s = self.period_s if self._charged_at is None else max(now - self._charged_at, 0.0)
        self._charged_at = now
        for d in drones:
            s, i = d.link.state, d.index
            pos[i] = (s.x_m, s.y_m) if s.x_m is not None and s.y_m is not None else d.home_m
            vel[i] = (s.vx_m_s, s.vy_m_s)
            landed[i] = not s.armed
            if d.ready and i not in stuck:
                seen[i] = min(clock.at(s.last_telemetry_wall), t_s)
            self._tank(d, t_s, bool(landed[i]), pos[i], dt_s, now)
            pay[i] = d.payload
        team = team_wind([getattr(d.link.state, "wind_m_s", None) for d in drones])  # their WIND
        ground = None if stations is None else stations.median(t_s)
        wind, peak = planner_wind(team, ground), peak_wind(team, ground)
        return Observations(pos, vel, pay, seen, readings, landed, wind, peak)

    def _tank(self, d: Drone, t_s: float, landed: bool, pos: np.ndarray, dt_s: float, now: float) -> None:
        """One tick of drone `d`'s tank: what its pump sprayed over the last dt_s mission seconds,
        a "tank empty" text, a refill: full after refill_due_s landed by the mission clock `now`
        (the crew's time; a lagging planner's ticks catch up faster, and counted it full early)."""
        d.payload = max(d.payload - d.link.state.spray_rate * self.max_rate * dt_s / self.ts, 0.0)
        if d.tank_text():
            d.payload = 0.0
        home = float(np.hypot(*(pos - self.station_m[d.index]))) <= HOME_RADIUS_M
        sysid = int(d.link.state.system_id or d.index + 1)
        if landed and home and d.ready:
            d.landed_since = now if d.landed_since is None else d.landed_since
            if d.payload >= self.full:
                return
            if self.confirm is not None:
                done = sysid in self._confirmed
                if not done:  # asked once, never again in the tick that confirms it
                    self.confirm.wait(sysid, t_s)
            else:
                done = now - d.landed_since >= self.refill_due_s
            if done:
                d.payload = self.full
                d.link.event("refilled" + (" (confirmed by the crew)" if self.confirm is not None else ""))
        else:
            d.landed_since = None
            if self.confirm is not None:
                self.confirm.leave(sysid)

    def apply(self, cmd: Commands, drones: Sequence[Drone]) -> None:
        """The tick's events (pump off, RTL, LAND, failsafe, take-off) as the drones' actions,
        then each guided drone's setpoint and pump level (off where the watchdog says no)."""
        for ev in cmd.events:
            d = drones[ev.vehicle]
            if ev.kind is EventKind.PUMP_OFF:
                d.set_rate(0.0)
            elif ev.kind in (EventKind.RTL, EventKind.LAND, EventKind.FAILSAFE):
                d.set_rate(0.0)
                d.start(d.link.finish("land" if ev.kind is EventKind.LAND else "rtl"), ev.kind)
            elif ev.kind is EventKind.TAKEOFF:
                d.start(d.takeoff(False), "takeoff")
        flown: list[tuple[Drone, float]] = []
        for d in drones:
            i = d.index
            if not (d.ready and cmd.guided[i]) or d.busy:
                d.set_rate(0.0)
                continue
            (x, y), (vx, vy) = cmd.setpoints_m[i], cmd.setpoint_velocities_m_s[i]
            d.link.set_target(Setpoint(float(x), float(y), self.alt_m, float(vx), float(vy)))
            flown.append((d, float(cmd.rates[i]) / self.max_rate if self.max_rate > 0 else 0.0))
        verdicts = self.watchdog.may_spray_all([d for d, _ in flown])
        for (d, rate), may in zip(flown, verdicts, strict=True):
            d.set_rate(self.watchdog.label_level(d, rate) if may else 0.0)


def relaunch(drones: Sequence[Drone], off: set[int]) -> None:
    """`fly --relaunch`: take off again each drone of `off` (out of the planner's control) that
    sits disarmed with its link up, e.g. landed by its GCS failsafe during a link loss; it
    rejoins the coverage once the take-off is under way."""
    for d in drones:
        if d.index in off and not d.busy and not d.link.state.armed and d.link.link_ok:
            d.link.event("relaunch: taking off again (--relaunch)")
            d.start(d.takeoff(False), "relaunch")
