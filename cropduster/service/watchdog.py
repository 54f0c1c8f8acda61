"""The service's pump watchdog: one verdict on whether a drone may spray now, used by the
controller tick and, between ticks, by one watch over the whole team.

A drone may spray while its link is up (telemetry within vehicles.link_timeout_s), the link's
progress watchdog sees it moving toward its target, the vehicle's own HEARTBEAT and position say
it is armed, in GUIDED (OFFBOARD on PX4), past its take-off and above vehicles.min_spray_alt_m
(`VehicleLink.spray_block`: never landed, landing or returning), and the controller's `SprayGate`
allows it at its measured position and where its measured velocity takes it within
GATE_LOOKAHEAD_S; with a product label, while its pump's measured dose leaves room
(`LabelWatch`, cropduster/service/label.py). A tick can come late on a busy machine or at a
high speedup; the watch between ticks turns a pump off as soon as the verdict does.
"""

from __future__ import annotations

import asyncio
import math
from collections.abc import Sequence
from typing import Any

import numpy as np

from cropduster.link.vehicle import RATE_STEP
from cropduster.safety import SprayGate
from cropduster.service.drone import Drone
from cropduster.service.label import LabelWatch

__all__ = ["GATE_LOOKAHEAD_S", "PumpWatchdog"]

# The spray gate looks this far ahead along the measured velocity (mission s): the watchdog's
# period plus a pump command's round trip, so the pump is off before the footprint leaves the
# field or reaches a no-spray margin, whenever the next controller tick comes.
GATE_LOOKAHEAD_S = 0.3
LABEL_SAID_S = 10.0  # a drone's "label reached" event is said at most once per this many mission s


class PumpWatchdog:
    """The spray verdicts of the team's drones, handed the controller's `SprayGate` (for real
    drones: `SafetyLayer.for_vehicles`), vehicles.min_spray_alt_m and the label's watch."""

    def __init__(
        self,
        gate: SprayGate,
        lookahead_s: float = GATE_LOOKAHEAD_S,
        min_alt_m: float = 1.0,
        label: LabelWatch | None = None,
    ) -> None:
        self.gate = gate
        self.lookahead_s = float(lookahead_s)
        self.min_alt_m = float(min_alt_m)
        self.label = label
        self._label_said: dict[int, float] = {}  # drone -> mission time of its last label event

    def gate_reason(self, d: Drone) -> str:
        """Why drone `d` may not spray: the vehicle's own state (`VehicleLink.spray_block`:
        disarmed, not guided, not airborne, below vehicles.min_spray_alt_m), or the gate's rule
        (in the field, the footprint on it and clear of no-spray zones, tank not empty) at its
        measured position or where its measured velocity takes it within the look-ahead; "" if
        it may."""
        return self.gate_reasons([d])[0]

    def gate_reasons(self, drones: Sequence[Drone]) -> list[str]:
        """`gate_reason` of each drone, the gate asked once for all of them (its rules hold
        point by point, so one call over the team is each drone's own verdict)."""
        out: list[str] = []
        asked: list[int] = []
        pts: list[tuple[float, float]] = []
        payloads: list[float] = []
        ahead = self.lookahead_s
        for k, d in enumerate(drones):
            why = d.link.spray_block(self.min_alt_m)
            s = d.link.state
            x_m, y_m = s.x_m, s.y_m
            if not why:
                if x_m is None or y_m is None:
                    why = "no_position"
                else:
                    asked.append(k)
                    pts += [(x_m, y_m), (x_m + s.vx_m_s * ahead, y_m + s.vy_m_s * ahead)]
                    payloads += [d.payload, d.payload]
            out.append(why)
        if asked:
            reasons = self.gate.reasons(np.array(pts, dtype=float), np.array(payloads, dtype=float))
            for j, k in enumerate(asked):
                out[k] = reasons[2 * j] or reasons[2 * j + 1]
        return out

    def may_spray(self, d: Drone) -> bool:
        """The tick's verdict: link up, progressing, and the gate allows it (the tick's own
        rate is capped at the label by the controller; the pump's dose so far is laid now)."""
        return self.may_spray_all([d])[0]

    def may_spray_all(self, drones: Sequence[Drone]) -> list[bool]:
        """`may_spray` for each drone, the gate asked once for the team."""
        if self.label is not None:
            for d in drones:
                self.label.update(d)
        asked = [d for d in drones if d.link.link_ok and not d.stuck]
        whys = dict(zip((d.index for d in asked), self.gate_reasons(asked), strict=True))
        return [whys.get(d.index) == "" for d in drones]

    def no_progress(self, drones: Sequence[Drone]) -> list[dict[str, Any]]:
        """This tick's interventions: a drone under our control that the progress watchdog says
        is not moving toward its target is out of the coverage (as a lost link: no telemetry
        time in the observations) and its pump is off."""
        out = []
        for d in drones:
            if d.stuck:
                why = next(
                    (w for _, w in reversed(d.link.events) if w.startswith("no progress:")), "no progress"
                )
                out.append(
                    {
                        "rule": "no_progress",
                        "vehicle": d.index,
                        "detail": f"{why}: pump off, out of the coverage",
                    }
                )
        return out

    def off_control(
        self, drones: Sequence[Drone], flying: Sequence[bool]
    ) -> tuple[set[int], list[dict[str, Any]]]:
        """The drones the controller has in its coverage (`flying`) that the planner no longer
        flies: disarmed, out of GUIDED (a failsafe RTL or LAND) or landed, with no take-off of
        ours under way. They stay out of the coverage, pump off, until a take-off of the
        planner's has them flying again (`VehicleLink.under_control`; docs/design.md#the-safety-layer).
        Returns their indices and an intervention for each drone newly off."""
        off: set[int] = set()
        out = []
        for d in drones:
            now = d.ready and flying[d.index] and not d.busy and not d.link.under_control
            if now:
                off.add(d.index)
                if not d.off_control:
                    s = d.link.state
                    what = (
                        f"not flown by the planner ({'armed' if s.armed else 'disarmed'}, mode "
                        f"{s.mode or '?'}): pump off, out of the coverage until it takes off again"
                    )
                    d.link.event(what)
                    out.append({"rule": "off_control", "vehicle": d.index, "detail": what})
            d.off_control = now
        return off, out

    def label_level(self, d: Drone, rate: float) -> float:
        """`rate`, down to what the label leaves drone `d` (LabelWatch.most, in RATE_STEP steps,
        never rounded up past it): the tick asks no more than the watch between ticks would let
        run, so the two never turn a pump on and off in turn. Asked at 0 too: the label's watch
        then still counts the horizon of a pump that runs until its pump-off is acknowledged."""
        if self.label is None:
            return rate
        most = self.label.most(d, rate)
        return rate if most >= rate else math.floor(most / RATE_STEP + 1e-9) * RATE_STEP

    def check_all(self, drones: Sequence[Drone]) -> None:
        """`check` each drone, the gate asked once for those whose pump runs on a live link."""
        asked = [d for d in drones if d.ready and d.want_rate > 0 and d.link.link_ok and not d.stuck]
        whys = dict(zip((d.index for d in asked), self.gate_reasons(asked), strict=True))
        for d in drones:
            self.check(d, whys.get(d.index))

    def check(self, d: Drone, why: str | None = None) -> None:
        """Between ticks: pump off as soon as the link goes quiet, the drone is stuck, or the
        gate forbids it (`why`, when the caller has asked it already), and down to what the
        label leaves (each said as an event of the link)."""
        if not d.ready:
            return
        if self.label is not None:
            self.label.update(d)
        if d.link.link_ok:
            d.quiet = False
        elif d.want_rate > 0 or d.unsure:
            if not d.quiet:  # said once per cut, however long the pump-off stays unanswered
                d.link.event("link quiet: pump off")
                d.quiet = True
            d.set_rate(0.0)
            return
        if d.stuck and d.want_rate > 0:
            d.link.event("no progress toward the target: pump off")
            d.set_rate(0.0)
        elif d.want_rate > 0 and (why := self.gate_reason(d) if why is None else why):
            d.link.event(f"spray gate between ticks ({why}): pump off")
            d.set_rate(0.0)
        elif self.label is not None and (level := self.label_level(d, d.want_rate)) < d.want_rate:
            self.label.cuts += 1
            now = float(self.label.clock())
            if now - self._label_said.get(d.index, -LABEL_SAID_S) >= LABEL_SAID_S:  # not every tick
                d.link.event(f"label reached ({self.label.dose.label}): pump at {level:.2f}")
                self._label_said[d.index] = now
            d.set_rate(level)

    async def watch(self, drones: Sequence[Drone], period_wall_s: float, stop: asyncio.Event) -> None:
        """Check every drone each `period_wall_s` until `stop` is set."""
        while not stop.is_set():
            await asyncio.sleep(period_wall_s)
            self.check_all(drones)
