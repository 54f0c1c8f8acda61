"""The per-drone actor of the service: one team member's link, our view of its tank, its current
long action (take-off, RTL, LAND) and its pump task, which drives the vehicle's pump to the
latest wanted level with one command in flight at a time."""

from __future__ import annotations

import asyncio
import logging
from collections.abc import Coroutine
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from cropduster.errors import LinkError
from cropduster.link.vehicle import VehicleLink

__all__ = ["LAST_PUMP_REPORTS", "Drone"]

log = logging.getLogger(__name__)
# At the stop the link stays open for this many more reports of the pump output, at most
# LAST_PUMP_REPORTS_S of vehicle time (and LAST_PUMP_REPORTS_WALL_S of wall at least): two, as the
# first may have left before the pump-off took effect (20 Hz from the ArduPilot link: 0.1 s)
LAST_PUMP_REPORTS = 2
LAST_PUMP_REPORTS_S = 1.0
LAST_PUMP_REPORTS_WALL_S = 0.2


@dataclass
class Drone:
    """One team member: its link, our view of its tank, and its current long action."""

    index: int
    link: VehicleLink
    home_m: np.ndarray
    alt_m: float
    payload: float
    ready: bool = False  # flying under our control at least once
    action: asyncio.Task[None] | None = None
    want_rate: float = 0.0  # pump level 0..1, as the link sends it (VehicleLink.spray_level)
    errors: list[str] = field(default_factory=list)
    landed_since: float | None = None
    unsure: bool = False  # the vehicle's pump may differ from the last acknowledged rate
    quiet: bool = False  # its link went quiet and the pump-off was said (once per cut)
    off_control: bool = False  # in the coverage but not flown by the planner (watchdog.off_control)
    _texts_seen: int = 0
    _inflight: asyncio.Task[None] | None = None
    _replaced: list[asyncio.Task[None]] = field(default_factory=list)  # cancelled actions
    _stopped: bool = False  # the run is ending: no pump command but the stop's own
    _pump_wake: asyncio.Event = field(default_factory=asyncio.Event)

    @property
    def busy(self) -> bool:
        """A long action (take-off, RTL, LAND) is under way."""
        return self.action is not None and not self.action.done()

    @property
    def stuck(self) -> bool:
        """Flying on our targets (not landed, not in a take-off, RTL or LAND of ours) and the
        link's progress watchdog says it is not moving toward them. The watchdog's verdict is
        only its own while the link flies: a drone that landed is not stuck."""
        return self.ready and self.link.flying and not self.busy and not self.link.state.progress_ok

    def start(self, coro: Coroutine[Any, Any, None], what: str) -> None:
        """Run ``coro`` as the drone's long action, cancelling the one under way (awaited by
        ``end_action``); a LinkError it raises becomes one of the drone's errors."""
        self._replaced = [t for t in self._replaced if not t.done()]
        if self.busy and self.action is not None:
            self.action.cancel()
            self._replaced.append(self.action)
        self.action = asyncio.get_running_loop().create_task(self._guard(coro, what))

    async def _guard(self, coro: Coroutine[Any, Any, None], what: str) -> None:
        """Await ``coro``, noting a LinkError."""
        try:
            await coro
        except LinkError as exc:
            self.note(f"{what} failed: {exc}")

    def cancel_action(self) -> None:
        """Cancel the long action under way and every one it replaced (awaited by
        ``end_action``): the stop's pump-off and RTL/LAND do not wait for them."""
        for t in (*self._replaced, self.action):
            if t is not None and not t.done():
                t.cancel()

    async def end_action(self) -> None:
        """Cancel the long actions (``cancel_action``) and wait for each to end, and for a pump
        command still in flight."""
        self.cancel_action()
        tasks = [t for t in (*self._replaced, self.action, self._inflight) if t is not None and not t.done()]
        if tasks:
            await asyncio.wait(tasks)
        self._replaced.clear()

    def note(self, what: str) -> None:
        """An error of this drone: kept for the summary, an event of its link, a warning."""
        self.errors.append(what)
        self.link.event(what)
        log.warning("cropduster fly: vehicle %d: %s", self.index + 1, what)

    async def takeoff(self, prepare: bool) -> None:
        """Prepare the vehicle (streams, parameters, EKF) if asked, arm and climb."""
        if prepare:
            await self.link.prepare()
        await self.link.arm_and_takeoff(self.alt_m)
        self.ready = True

    def set_rate(self, fraction: float) -> None:
        """Want the pump at ``fraction`` (0..1, quantised by the link): the pump task sends it;
        a pump-off cancels the command in flight and goes at once."""
        if self._stopped:  # the stop has turned the pump off: nothing overrides it
            return
        f = self.link.spray_level(fraction)
        if f != self.want_rate:
            self.want_rate = f
            if f == 0.0 and self._inflight is not None and not self._inflight.done():
                self._inflight.cancel()  # pump off goes now, not after an unanswered command
            self._pump_wake.set()

    async def pump(self) -> None:
        """Drive the pump to the latest wanted level (one command in flight at a time; a
        pump-off cancels the one in flight, which this task awaits); returns at the stop."""
        while True:
            await self._pump_wake.wait()
            self._pump_wake.clear()
            if self._stopped:
                return
            want = self.want_rate
            known = not self.unsure and want == self.link.state.spray_rate
            if known or (self.busy and want > 0):
                continue
            self._inflight = asyncio.get_running_loop().create_task(self.link.set_spray(want))
            self.unsure = True  # sent, maybe obeyed, not yet acknowledged
            try:
                await self._inflight
                self.unsure = False
            except asyncio.CancelledError:
                task = asyncio.current_task()
                if task is not None and task.cancelling():
                    raise
                self._pump_wake.set()
            except LinkError as exc:
                self.note(f"pump {want:.2f} not confirmed: {exc}")
                self._pump_wake.set()
                await asyncio.sleep(0.05)

    async def stop_pump(self, timeout_wall_s: float) -> None:
        """End the pump task's commands: none is sent after this returns (the one in flight is
        cancelled and waited for), so the stop's own pump-off is the vehicle's last, and the
        pump task returns. Cancelling the pump task alone is not enough: on Python 3.11 a cancel
        that lands with the ACK is swallowed by wait_for, and the task would go on to send the
        rate it wanted next."""
        self._stopped = True
        self.want_rate = 0.0
        self._pump_wake.set()
        t = self._inflight
        if t is not None and not t.done():
            t.cancel()
            await asyncio.wait([t], timeout=timeout_wall_s)

    async def last_pump_reports(self, speedup: float) -> None:
        """Wait for LAST_PUMP_REPORTS more reports of the pump output (bounded), so that the tlog,
        which the application record reads, ends with the level the stop left and holds the
        litres that flowed until the pump-off took effect."""
        loop = asyncio.get_running_loop()
        state = self.link.state
        want = state.pump_reports + LAST_PUMP_REPORTS
        end = loop.time() + max(LAST_PUMP_REPORTS_S / speedup, LAST_PUMP_REPORTS_WALL_S)
        while state.pump_reports < want and loop.time() < end:
            await asyncio.sleep(0.005)

    def tank_text(self) -> bool:
        """True once the vehicle said its tank ran dry (new texts only)."""
        texts = self.link.state.texts
        new, self._texts_seen = texts[self._texts_seen :], len(texts)
        return any("tank empty" in t.lower() for t in new)
