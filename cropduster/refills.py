"""The refill cycle as a crew runs it (docs/design.md#refills), inside the Controller, no I/O.

A drone must go when what is left, less what its current rate spends in one more tick, would
reach the floor (`vehicles.refill_below`, default 0.15): so the pump is never on below it, and it
is off for the whole trip. Staggered (`refill.stagger`), it may go earlier, from EARLY x the
floor, but only while its station has a free slot and only when a teammate is due there (at its
rate now) within one service of its own due time: the refills that would queue together spread
over the tender's time, and no other trip is added. `refill_below = 0` is "when empty" (no
look-ahead, nothing staggered); with it and no `[refill]` the dry tank flies RTL home (the
Controller's dry-tank cycle).

A tender (`refill.station_m`; by default one at each drone's home) serves `refill.stations`
drones at once: a sent drone holds a slot from its grant until it is airborne again, full.
Without a free slot it queues at its own hold point (2 x footprint + separation per place in the
team, from the station toward the field's middle, inside the geofence), hovering or landed
(`refill.wait`); a freed slot goes to the most urgent (least left for its threshold, ties to the
longest waiting) or the nearest (`refill.queue`). Per drone: FLYING -> TO_STATION (guided, pump
off, on a route inside the field, speeding up to max speed and braking into its end) [-> QUEUED]
-> LAND at the station, once there and slow -> LANDED for refill_s and a full tank -> TAKEOFF
-> FLYING again.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from enum import StrEnum
from typing import Any

import numpy as np

from cropduster.config import Mission
from cropduster.config.refill import RefillSpec
from cropduster.controller_io import Event, EventKind, Observations
from cropduster.guidance.routes import Route, route_inside

__all__ = ["Phase", "RefillCrew", "Trip", "DRY", "ARRIVE_M", "ARRIVE_SPEED_M_S", "EARLY", "refills_text"]

DRY = 1e-9  # a tank at or below this fraction of the payload is empty
# within this of its target at the end of its route, a drone has arrived: half the crew's 3 m
# refill radius (cropduster.service.tick, cropduster_sim.world), so its landing drift is covered
ARRIVE_M = 1.5
# staggered, a drone may leave from this many times refill_below when the tender is free: it
# refills then rather than queueing later with the others (bench/refill.py measures the rules)
EARLY = 2.0
ARRIVE_SPEED_M_S = 0.5  # and this slow: sent to LAND passing at speed, an emulated drone touched down 9 m on


def _landed(obs: Observations, n: int) -> np.ndarray:
    """Each drone's landed flag (Observations fills it; None reads as airborne)."""
    return np.zeros(n, dtype=bool) if obs.landed is None else np.asarray(obs.landed, dtype=bool)


class Trip:
    """A refill route flown from t0_s at its speed, from a standstill to a standstill at `accel`
    (a trapezoid in time along it): a drone can follow it, so it neither trails a reference
    racing ahead nor overshoots its end at full speed and creeps back (a route flown at 6 m/s
    from its first instant to its last carried an emulated drone 7 m past its station)."""

    def __init__(self, route: Route, t0_s: float, accel_m_s2: float) -> None:
        self.route, self.t0_s = route, float(t0_s)
        self.vmax = float(route.speeds.max()) if len(route.speeds) else 1.0
        self.length = float(route.duration) * self.vmax
        self.accel = max(float(accel_m_s2), 1e-6)
        self.v = min(self.vmax, math.sqrt(self.accel * self.length))  # peak: short trips never cruise
        self.ramp_s = self.v / self.accel  # to full speed, and from it to a stop
        self.duration = (self.length / self.v + self.ramp_s) if self.v > 0 else 0.0

    def along_m(self, t_s: float) -> float:
        """Metres flown along the route by mission time t_s."""
        t = min(max(t_s - self.t0_s, 0.0), self.duration)
        a, v, ramp = self.accel, self.v, self.ramp_s
        if t <= ramp:
            return 0.5 * a * t * t
        left = self.duration - t
        if left <= ramp:
            return self.length - 0.5 * a * left * left
        return 0.5 * v * ramp + v * (t - ramp)

    def position(self, t_s: float) -> np.ndarray:
        """The reference point at mission time t_s (held at both ends)."""
        return np.asarray(self.route.position(min(self.along_m(t_s), self.length) / self.vmax), dtype=float)


class Phase(StrEnum):
    """Where a drone is in the refill cycle (see the module doc)."""

    FLYING = "flying"
    RETURNING = "returning"  # the dry-tank cycle: RTL home, the autopilot lands
    TO_STATION = "to_station"
    QUEUED = "queued"
    LANDING = "landing"
    LANDED = "landed"
    TAKING_OFF = "taking_off"


class RefillCrew:
    """Per-drone refill phases, the tender's slots and queue, and the counts the summary reports
    (`refills` per drone, `queue_s`: seconds each drone spent queued)."""

    def __init__(self, mission: Mission, clamp: Callable[[np.ndarray], np.ndarray], period_s: float) -> None:
        veh, ref = mission.vehicles, mission.refill or RefillSpec()
        below = float(veh.refill_below)
        # no [refill] and refill_below 0: the dry-tank cycle, RTL home when empty (the module doc)
        self.home_only = mission.refill is None and below == 0.0
        self.n = n = int(veh.count)
        self.full = float(veh.payload)
        self.ts = float(mission.field.time_scale_s)
        self.period_s = float(period_s)
        self.refill_s = float(veh.refill_s)
        self.vmax = float(veh.max_speed_m_s)
        self.polygon = mission.field.polygon
        self.floor = max(below, DRY)
        self.lookahead = below > 0.0  # 0: the tank runs dry first
        self.stagger = bool(ref.stagger) and self.lookahead  # "when empty" has nothing to spread
        self.capacity = int(ref.stations)
        self.queue_rule = str(ref.queue)
        self.land_to_wait = ref.wait == "land"
        homes = np.asarray(veh.initial_m, dtype=float).reshape(n, 2)
        self.station = homes.copy() if self.home_only else clamp(ref.stations_m(homes))
        middle = np.array(mission.field.polygon.representative_point().coords[0])
        gap = 2.0 * float(veh.footprint_radius_m) + max(float(veh.min_separation_m), ARRIVE_M)
        hold = np.empty((n, 2))
        for i in range(n):  # each drone its own hold point, off the station toward the field
            u = middle - self.station[i]
            u = u / max(float(np.hypot(*u)), 1e-9)
            hold[i] = self.station[i] + (i + 1) * gap * u
        self.hold = clamp(hold)
        self._clamp = clamp
        self.phase = [Phase.FLYING] * n
        self.landed_at = np.full(n, math.nan)
        self.queued_at = np.full(n, math.nan)
        self.slots: set[int] = set()  # drones holding a slot, over every station
        keys = [(round(float(p[0]), 3), round(float(p[1]), 3)) for p in self.station]
        self.group = [[j for j in range(n) if keys[j] == keys[i]] for i in range(n)]  # share i's
        # staggered: each drone may go from EARLY x the floor, when its station has a free slot
        self.threshold = np.full(n, min(self.floor * (EARLY if self.stagger else 1.0), 0.95))
        self.refills = np.zeros(n, dtype=int)
        self.queue_s = np.zeros(n)
        self.why: dict[int, str] = {}
        self.accel = float(veh.max_accel_m_s2)
        self._route: list[Trip | None] = [None] * n
        self._target = self.station.copy()
        self._held_down = np.zeros(n, dtype=bool)  # queued and landed at its hold point

    # ---------------------------------------------------------------- what the controller asks
    def report(self) -> dict[str, list[int] | list[float]]:
        """The summary's keys: `refills` completed and `refill_queue_s` (s queued), per drone."""
        return {"refills": [int(k) for k in self.refills], "refill_queue_s": [float(q) for q in self.queue_s]}

    def guided(self) -> np.ndarray:
        """Drones the planner flies (setpoints sent): coverage, the trip, hovering in the queue."""
        return np.array(
            [
                p is Phase.FLYING
                or (p is Phase.TO_STATION and self._route[i] is not None)
                or (p is Phase.QUEUED and not self._held_down[i])
                for i, p in enumerate(self.phase)
            ]
        )

    def spraying(self) -> np.ndarray:
        """Drones whose pump may run: only those in the coverage (FLYING)."""
        return np.array([p is Phase.FLYING for p in self.phase])

    def routed(self, t_s: float) -> dict[int, tuple[np.ndarray, np.ndarray]]:
        """Setpoint and velocity one period after t_s of every drone on a refill route."""
        out: dict[int, tuple[np.ndarray, np.ndarray]] = {}
        for i, r in enumerate(self._route):
            if r is None:
                continue
            a = r.position(t_s + self.period_s)
            b = r.position(t_s + 2 * self.period_s)
            out[i] = (a, (b - a) / self.period_s)
        return out

    def target(self, i: int) -> np.ndarray:
        """Where drone i is heading in the cycle (its goal while away from the coverage)."""
        return self._target[i].copy()

    # ---------------------------------------------------------------- the cycle
    def step(self, t_s: float, obs: Observations, link: np.ndarray, rates: np.ndarray) -> list[Event]:
        """One tick of the cycle: triggers, arrivals, landings, refills, take-offs and the queue.
        `rates` are the rates sent last tick (what the pump spends now)."""
        events: list[Event] = []
        for i in range(self.n):
            events += self.advance(i, t_s, obs, link, rates)
        return events + self.serve(t_s, obs)

    def advance(
        self, i: int, t_s: float, obs: Observations, link: np.ndarray, rates: np.ndarray
    ) -> list[Event]:
        """Drone i's own transitions this tick (the queue is `serve`'s, after every drone's)."""
        events: list[Event] = []
        landed = _landed(obs, self.n)
        left = obs.payload_left
        pos = obs.positions_m
        ph = self.phase[i]
        if ph is Phase.FLYING and link[i] and self.full > 0:
            spend = float(rates[i]) * self.period_s / self.ts  # this tick, at its rate
            must = left[i] - (spend if self.lookahead else 0.0) <= self.floor * self.full
            want = left[i] <= self.threshold[i] * self.full
            # early only straight to a free slot, and only to avoid a queue at its floor
            spaced = not self.stagger or (self._open(i) and self._crowded(i, obs, rates))
            if self.home_only and must:
                events += [
                    Event(EventKind.PUMP_OFF, i, "tank empty"),
                    Event(EventKind.RTL, i, "tank empty: refill at home"),
                ]
                self.phase[i] = Phase.RETURNING
            elif must or (want and spaced):
                events += self._send(i, t_s, obs)
        elif ph is Phase.TO_STATION and self._arrived(i, t_s, obs) and i in self.slots:
            events.append(Event(EventKind.LAND, i, "at the refill station"))
            self._route[i] = None
            self.phase[i] = Phase.LANDING
        elif ph is Phase.QUEUED and self._arrived(i, t_s, obs) and self.land_to_wait:
            if not self._held_down[i]:
                events.append(Event(EventKind.LAND, i, "queued: lands at its hold point"))
                self._held_down[i] = True
                self._route[i] = None
        elif ph in (Phase.LANDING, Phase.RETURNING) and landed[i]:
            self.phase[i] = Phase.LANDED
            self.landed_at[i] = t_s
        elif (
            ph is Phase.LANDED
            and t_s - self.landed_at[i] >= self.refill_s
            and left[i] >= self.full * (1 - DRY)
            and link[i]
        ):
            events.append(Event(EventKind.TAKEOFF, i, "refilled"))
            self.phase[i] = Phase.TAKING_OFF
        elif ph is Phase.TAKING_OFF and not landed[i]:
            self.phase[i] = Phase.FLYING
            self.slots.discard(i)
            self.refills[i] += 1
            if not self.home_only:
                self.why[i] = f"rejoins after refill {self.refills[i]}"
        elif ph is Phase.TO_STATION and self._route[i] is None and not landed[i]:
            self._go(i, t_s, pos[i], self.station[i])  # airborne again from its hold point
        return events

    def _send(self, i: int, t_s: float, obs: Observations) -> list[Event]:
        """Drone i leaves the coverage for the station, or for the queue when no slot is free."""
        frac = obs.payload_left[i] / self.full
        self.why[i] = f"refill: {frac:.0%} left (threshold {self.threshold[i]:.0%})"
        ev = [Event(EventKind.PUMP_OFF, i, "refill")]
        if self._free(i):
            self.slots.add(i)
            self.phase[i] = Phase.TO_STATION
            self._go(i, t_s, obs.positions_m[i], self.station[i])
        else:
            self.phase[i] = Phase.QUEUED
            self.queued_at[i] = t_s
            self._go(i, t_s, obs.positions_m[i], self.hold[i])
        return ev

    def serve(self, t_s: float, obs: Observations) -> list[Event]:
        """Free slots to queued drones, by the queue rule; a drone landed at its hold takes off."""
        events: list[Event] = []
        landed = _landed(obs, self.n)
        for i in self.waiting(obs):
            if not self._free(i):
                continue
            if self._held_down[i] and not landed[i]:
                continue  # still settling onto its hold point: take it next tick
            self.slots.add(i)
            self.queue_s[i] += t_s - self.queued_at[i]
            self.phase[i] = Phase.TO_STATION
            if self._held_down[i]:
                events.append(Event(EventKind.TAKEOFF, i, "its turn at the refill station"))
                self._held_down[i] = False
                self._route[i] = None
                self._target[i] = self.station[i]
            else:
                self._go(i, t_s, obs.positions_m[i], self.station[i])
        return events

    def waiting(self, obs: Observations) -> list[int]:
        """The queued drones in the order the queue rule serves them: `urgent`, the least left
        for its own threshold first, then the longest waiting; else the shortest trip first."""
        waiting = [i for i, p in enumerate(self.phase) if p is Phase.QUEUED]
        if self.queue_rule == "urgent":
            waiting.sort(
                key=lambda i: (
                    round(float(obs.payload_left[i]) / (float(self.threshold[i]) * self.full), 2),
                    self.queued_at[i],
                )
            )
        else:
            waiting.sort(key=lambda i: (float(np.hypot(*(obs.positions_m[i] - self.station[i]))), i))
        return waiting

    def _free(self, i: int) -> bool:
        """Whether drone i's station has a free slot (`refill.stations` per station point)."""
        return sum(j in self.slots for j in self.group[i]) < self.capacity

    def _open(self, i: int) -> bool:
        """Whether drone i's station has a free slot and nobody queued for it (an early drone
        never takes a slot ahead of one that had to go)."""
        return self._free(i) and not any(self.phase[j] is Phase.QUEUED for j in self.group[i])

    def _due_s(self, i: int, obs: Observations, rates: np.ndarray) -> float:
        """Seconds until drone i reaches its floor at the rate it sprays now (inf: not spraying)."""
        per_s = float(rates[i]) / self.ts
        left = float(obs.payload_left[i]) - self.floor * self.full
        return max(left, 0.0) / per_s if per_s > 0 else math.inf

    def _crowded(self, i: int, obs: Observations, rates: np.ndarray) -> bool:
        """Whether drone i, waiting for its floor, would meet a teammate at its station: another
        drone in the coverage due there within one service (the trip there and back at max speed
        and refill_s) of i's own due time. Only then does an early trip save the team a queue;
        otherwise it is one more trip (bench/refill.py)."""
        due = self._due_s(i, obs, rates)
        if not math.isfinite(due):
            return False
        trip = 2.0 * float(np.hypot(*(obs.positions_m[i] - self.station[i]))) / self.vmax
        service = self.refill_s + trip
        return any(
            j != i and self.phase[j] is Phase.FLYING and abs(self._due_s(j, obs, rates) - due) < service
            for j in self.group[i]
        )

    def _go(self, i: int, t_s: float, start: np.ndarray, to: np.ndarray) -> None:
        """Route drone i from `start` to `to` inside the field at max speed, speeding up and
        braking at vehicles.max_accel_m_s2 (`Trip`), from t_s; a start measured just past the
        field's edge (GPS, a gust) is taken at the nearest allowed point."""
        inside = self._clamp(np.asarray(start, dtype=float).reshape(1, 2))[0]
        self._route[i] = Trip(route_inside(self.polygon, to, self.vmax, start=inside), t_s, self.accel)
        self._target[i] = to

    def _arrived(self, i: int, t_s: float, obs: Observations) -> bool:
        """Drone i is at the end of its route, within ARRIVE_M of its target and slower than
        ARRIVE_SPEED_M_S (a LAND at speed drifts on past the station before touching down)."""
        r = self._route[i]
        done = r is None or t_s - r.t0_s >= r.duration
        near = float(np.hypot(*(obs.positions_m[i] - self._target[i]))) <= ARRIVE_M
        return done and near and float(np.hypot(*obs.velocities_m_s[i])) <= ARRIVE_SPEED_M_S


def refills_text(summary: Mapping[str, Any]) -> str:
    """The summary's refills as one line (each drone's count, seconds queued and per refill);
    '' when no drone refilled. `simulate` and `fly` print it."""
    counts, queued = summary.get("refills", ()), summary.get("refill_queue_s", ())
    if not any(counts):
        return ""
    per = ", ".join(
        f"drone {i}: {k} refills, queued {q:.1f} s ({q / k if k else 0.0:.1f} s per refill)"
        for i, (k, q) in enumerate(zip(counts, queued, strict=True))
    )
    return f"refills: {per}"
