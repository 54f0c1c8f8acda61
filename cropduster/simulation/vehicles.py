"""In-process vehicles for `cropduster simulate`: the team the Controller flies without sockets.

Each vehicle flies its setpoint exactly (its position at the next tick is the setpoint the
Controller sent, the paper's virtual vehicle), carries a tank charged what its pump releases
(rate x dt, never below zero), and obeys the events: RTL flies home at `vehicles.max_speed_m_s`
on a path inside the field, then lands (`altitude_m` at LAND_SPEED_M_S); landed within
STATION_RADIUS_M of its refill station (`refill.station_m`, default its home), its tank is
refilled once `vehicles.refill_s` have passed (as the emulator's crew does); TAKEOFF climbs to
`altitude_m` at CLIMB_SPEED_M_S, then it is guided again.

A link cut (`cuts`: (vehicle, from_s, to_s)) silences the vehicle's telemetry: the planner sees
its last report and its link time stops; commands still reach it (a one-way telemetry loss).
"""

from __future__ import annotations

from collections.abc import Sequence
from enum import StrEnum

import numpy as np

from cropduster.config import Mission
from cropduster.config.refill import station_points
from cropduster.controller_io import Commands, EventKind, Observations
from cropduster.guidance.routes import Route, route_inside
from cropduster.sensors import Reading, ReadingBatch

__all__ = ["Mode", "InProcessTeam", "LAND_SPEED_M_S", "CLIMB_SPEED_M_S", "STATION_RADIUS_M"]

LAND_SPEED_M_S = 1.0  # ArduCopter descends 1.5 m/s high up, 0.5 m/s near the ground
CLIMB_SPEED_M_S = 2.5  # ArduCopter WPNAV_SPEED_UP default
STATION_RADIUS_M = 3.0  # landed this near its station, a drone is refilled (the emulator's 3 m)


class Mode(StrEnum):
    """What the in-process autopilot is doing with a drone."""

    GUIDED = "guided"
    RTL = "rtl"
    LANDING = "landing"
    LANDED = "landed"
    CLIMBING = "climbing"


class InProcessTeam:
    """Positions, velocities, tanks and modes of the mission's drones (metres, seconds)."""

    def __init__(self, mission: Mission, cuts: Sequence[tuple[int, float, float]] = ()) -> None:
        veh = mission.vehicles
        self.mission = mission
        self.n = n = int(veh.count)
        self.home_m = np.asarray(veh.initial_m, dtype=float).reshape(n, 2)
        self.station_m = station_points(mission.refill, self.home_m)
        self.positions_m = self.home_m.copy()
        self.velocities_m_s = np.zeros((n, 2))
        self.payload = np.full(n, float(veh.payload))
        self.mode = [Mode.GUIDED] * n
        self.since = np.zeros(n)  # when the current mode began (s)
        self._route: list[Route | None] = [None] * n
        self._land_s = float(veh.altitude_m) / LAND_SPEED_M_S
        self._climb_s = float(veh.altitude_m) / CLIMB_SPEED_M_S
        self.refills = np.zeros(n, dtype=int)
        for i, a, b in cuts:
            if not (0 <= i < n and 0 <= a < b):
                raise ValueError(f"link cut {(i, a, b)!r}: need a vehicle index and from < to")
        self.cuts = tuple(cuts)
        self._seen_pos = self.positions_m.copy()
        self._seen_vel = self.velocities_m_s.copy()
        self._seen_t = np.zeros(n)

    def _cut(self, i: int, t_s: float) -> bool:
        """Whether drone i's link is cut at t_s."""
        return any(j == i and a <= t_s < b for j, a, b in self.cuts)

    def observe(self, t_s: float, readings: Sequence[Reading] | ReadingBatch = ()) -> Observations:
        """What the planner receives at t_s (telemetry of every drone whose link is up)."""
        for i in range(self.n):
            if not self._cut(i, t_s):
                self._seen_pos[i] = self.positions_m[i]
                self._seen_vel[i] = self.velocities_m_s[i]
                self._seen_t[i] = t_s
        landed = np.array([m in (Mode.LANDED, Mode.CLIMBING) for m in self.mode])
        return Observations(
            self._seen_pos.copy(),
            self._seen_vel.copy(),
            self.payload.copy(),
            self._seen_t.copy(),
            readings,
            landed,
        )

    def apply(self, t_s: float, cmd: Commands, dt_s: float, dt_model: float) -> None:
        """Release the commanded sprays for one step (the tank pays), then move: guided drones
        to their setpoints, the others by their mode; events switch modes."""
        rates = np.asarray(cmd.rates, dtype=float)
        self.payload = np.maximum(self.payload - rates * dt_model, 0.0)
        for ev in cmd.events:
            i = ev.vehicle
            if ev.kind in (EventKind.RTL, EventKind.FAILSAFE) and self.mode[i] is Mode.GUIDED:
                vmax = float(self.mission.vehicles.max_speed_m_s)
                self._route[i] = route_inside(
                    self.mission.field.polygon, self.home_m[i], vmax, start=self.positions_m[i]
                )
                self._switch(i, Mode.RTL, t_s)
            elif ev.kind == EventKind.LAND and self.mode[i] is Mode.GUIDED:
                self._switch(i, Mode.LANDING, t_s)
            elif ev.kind == EventKind.TAKEOFF and self.mode[i] is Mode.LANDED:
                self._switch(i, Mode.CLIMBING, t_s)
        t_next = t_s + dt_s
        refill_s = float(self.mission.vehicles.refill_s)
        for i in range(self.n):
            m = self.mode[i]
            if m is Mode.GUIDED:
                self.positions_m[i] = cmd.setpoints_m[i]
                self.velocities_m_s[i] = cmd.setpoint_velocities_m_s[i]
                continue
            self.velocities_m_s[i] = 0.0
            if m is Mode.RTL:
                r = self._route[i]
                assert r is not None, "an RTL-ing vehicle has its route home"
                self.positions_m[i] = r.position(t_next - self.since[i])
                if t_next - self.since[i] >= r.duration:
                    self._switch(i, Mode.LANDING, t_next)
            elif m is Mode.LANDING and t_next - self.since[i] >= self._land_s:
                self._switch(i, Mode.LANDED, t_next)
            elif (
                m is Mode.LANDED
                and t_next - self.since[i] >= refill_s
                and self.payload[i] < float(self.mission.vehicles.payload)
                and float(np.hypot(*(self.positions_m[i] - self.station_m[i]))) <= STATION_RADIUS_M
            ):
                self.payload[i] = float(self.mission.vehicles.payload)
                self.refills[i] += 1
            elif m is Mode.CLIMBING and t_next - self.since[i] >= self._climb_s:
                self._switch(i, Mode.GUIDED, t_next)

    def _switch(self, i: int, mode: Mode, t_s: float) -> None:
        """Put drone i into `mode` from t_s."""
        self.mode[i] = mode
        self.since[i] = t_s
