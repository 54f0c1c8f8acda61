"""The readings' way through the service: from the ingest queue, validated and logged at the tick
they arrive by, to the controller once per sensor period.

Each reading keeps its own arrival time (stamped by the ingest queue on the mission clock), so
the backlog a stalled planner drains is validated and fed as the input it was, never as late
input. Validation turns the readings into arrays once (cropduster.sensors.checks); they stay
arrays, on the mission clock, until the estimate takes them.
"""

from __future__ import annotations

import bisect
import math
from collections.abc import Callable, Sequence

from cropduster.config import Mission
from cropduster.sensors import Reading, ReadingBatch, ReadingValidator
from cropduster.sensors.ingest import Item, Malformed, ReadingQueue
from cropduster.service.rundir import RunDirectory

__all__ = ["ReadingFeed"]


def _arrival(item: tuple[float, ReadingBatch]) -> float:
    """The receive time of a held batch (the sort key of the held list)."""
    return item[0]


class ReadingFeed:
    """The ingest queue, the validator and the validated readings held for the controller:
    released at the first tick at or after their arrival, once per sensor period (the estimate
    assimilates one sensor period at a time, as in `simulate`, whatever the bursts)."""

    def __init__(
        self,
        mission: Mission,
        run: RunDirectory,
        period_s: float,
        queue_size: int,
        clock: Callable[[], float],
    ) -> None:
        self.run = run
        self.period_s = float(period_s)
        self.validator = ReadingValidator(mission, count_gaps=True)
        self.queue = ReadingQueue(queue_size, on_overflow=self._overflowed, clock=clock)
        self.t = 0.0  # the latest tick's mission time (an overflow is logged at it)
        self._pending: list[tuple[float, ReadingBatch]] = []
        self._feed_period = max(float(mission.sensors.period_s), self.period_s)
        self._next_feed = 0.0

    @property
    def held(self) -> int:
        """Validated readings waiting for their tick."""
        return sum(len(b) for _, b in self._pending)

    @property
    def missed(self) -> int:
        """Sensor samples that never arrived (lost before our socket: counted by the validator)."""
        return self.validator.missed

    def _overflowed(self, item: Item) -> None:
        """A reading the full queue refused, logged as rejected."""
        self.run.reading(self.t, item, "rejected", "overflow")

    def ingest(self, t_s: float) -> ReadingBatch:
        """Validate everything queued as received at mission time t_s (replay: the recorded
        receive time) and log every item with its verdict; the accepted readings on the mission
        clock."""
        return self.validate(t_s, self.queue.drain())

    def validate(self, t_s: float, items: Sequence[Item]) -> ReadingBatch:
        """Validate `items` as received at t_s, log each with its verdict, and hand back the
        accepted ones on the mission clock (the estimator then needs no offset of its own)."""
        checked = self.validator.check([x for x in items if not isinstance(x, Malformed)], t_s)
        for x in items:
            if isinstance(x, Malformed):
                self.run.reading(t_s, x, "rejected", f"malformed: {x.reason}")
        for r in checked.accepted:
            self.run.reading(t_s, r, "accepted")
        for bad, why in checked.rejected:
            self.run.reading(t_s, bad, "rejected", why)
        if items:
            self.run.flush_readings()
        return checked.on_mission_clock()

    def receive(self, received_s: float) -> None:
        """Validate and log what is queued as received at mission time `received_s` (replay)."""
        self._hold(received_s, self.ingest(received_s))

    def receive_arrived(self, t_s: float) -> None:
        """Validate and log what is queued, each reading as received at its own arrival (the
        queue's stamp), a controller period's arrivals together at the latest of them: a tick
        that comes late (a stall) takes its backlog as the input it was, not as late input."""
        groups: dict[int, list[tuple[float, Item]]] = {}
        for arrival, item in self.queue.drain_timed():  # as logged (ms): a replay groups alike
            a = round(t_s if arrival is None else arrival, 3)
            groups.setdefault(math.floor(a / self.period_s + 1e-9), []).append((a, item))
        for key in sorted(groups):
            g = groups[key]
            rx = max(a for a, _ in g)
            self._hold(rx, self.validate(rx, [x for _, x in g]))

    def _hold(self, received_s: float, readings: ReadingBatch) -> None:
        """Keep `readings` for the controller, in arrival order."""
        if not len(readings):
            return
        item = (received_s, readings)
        if self._pending and received_s < self._pending[-1][0]:
            bisect.insort_right(self._pending, item, key=_arrival)
        else:
            self._pending.append(item)

    def take(self, t_s: float, received_s: float | None = None) -> ReadingBatch | list[Reading]:
        """The readings for tick t_s: what is queued is validated first (each reading at its own
        arrival, or all at `received_s` when given: replay), then, once per sensor period, every
        held reading received by t_s ([] when there is none)."""
        self.t = t_s
        if len(self.queue):
            if received_s is None:  # each reading at its own arrival (a late tick is not late input)
                self.receive_arrived(t_s)
            else:
                self.receive(max(t_s, received_s))
        if t_s < self._next_feed - 1e-9:  # the estimate takes one sensor period at a time
            return []
        k = bisect.bisect_right(self._pending, t_s + 1e-9, key=_arrival)
        batches = [b for _, b in self._pending[:k]]
        del self._pending[:k]
        while self._next_feed <= t_s + 1e-9:
            self._next_feed += self._feed_period
        return ReadingBatch.joined(batches) if batches else []
