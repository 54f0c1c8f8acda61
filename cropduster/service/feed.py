"""The readings' way through the service: from the ingest queue, validated and logged at the tick
they arrive by, to the controller once per sensor period.

Each reading keeps its own arrival time (stamped by the ingest queue on the mission clock), so
the backlog a stalled planner drains is validated and fed as the input it was, never as late
input. Validation turns the readings into arrays once (cropduster.sensors.checks); they stay
arrays, on the mission clock, until the estimate takes them.

A weather station's wind (a WindReading) passes the same checks as a pest reading, in its own
call (registered, at its position, in the field, on the network's clock, not stale, not a
repeat); an accepted one goes to `winds` (cropduster.weather.stations), never to the estimate.

Trust (docs/sensors.md): the validator accepts the mission's registered sensors only; with keys
(``sensors.keys`` or the registry's key column) the queue verifies every datagram first; each
source gets a share of SHARE times what the registered sensors send, and at once SHARE times the
samples of one ``sensors.max_age_s`` (a backlog after a stall; cropduster.sensors.limits).
Every verdict is counted exactly (``validator.counts``, the refusals before the queue folded in);
readings.csv keeps every accepted reading and a sample of the rejected ones (per reason
SAMPLE_BURST rows at once, then SAMPLE_PER_S per mission second: cropduster.sensors.limits), and
the log tells the refusals once per reason per second.
"""

from __future__ import annotations

import bisect
import logging
import math
from collections.abc import Callable, Sequence

from cropduster.config import Mission
from cropduster.estimator.robust import default_max_value
from cropduster.sensors import Reading, ReadingBatch, ReadingValidator, WindReading
from cropduster.sensors.auth import Verifier
from cropduster.sensors.ingest import Item, Malformed, ReadingQueue
from cropduster.sensors.limits import RefusalLog, RowSampler, SourceLimiter
from cropduster.sensors.registry import drone_ids, keys_for
from cropduster.service.rundir import RunDirectory
from cropduster.weather.stations import StationWinds

__all__ = ["SHARE", "ReadingFeed"]

log = logging.getLogger(__name__)

SHARE = 2.0  # a source may send this many times what every registered sensor sends together


def _arrival(item: tuple[float, ReadingBatch]) -> float:
    """The receive time of a held batch (the sort key of the held list)."""
    return item[0]


class _RefusedRow:
    """A datagram refused before it was parsed, as a readings.csv row (its text in `value`)."""

    def __init__(self, raw: str) -> None:
        self.value = raw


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
        # called with each batch's verdicts: (accepted readings, [(rejected item, reason)])
        self.listeners: list[Callable[[list[Reading], list[tuple[object, str]]], None]] = []
        self.period_s = float(period_s)
        self.validator = ReadingValidator(mission, count_gaps=True)
        self.winds = StationWinds(self.validator.max_age_s)  # the weather stations' latest
        if mission.sensors.max_value is None:  # the mission's own scales bound a believable reading
            self.validator.max_value = default_max_value(mission) or math.inf
        registry = self.validator.registry
        keys = keys_for(mission, registry)
        self.verifier = None if keys is None else Verifier(keys, registered=registry)
        ground = len(registry) - len(drone_ids(mission))
        n, period = ground + int(mission.vehicles.count), float(mission.sensors.period_s)
        backlog = max(self.validator.max_age_s / period, 2.0)  # samples a stall may hold
        limiter = SourceLimiter(SHARE * n / period, SHARE * n * backlog + 64.0, clock)
        self.queue = ReadingQueue(
            queue_size, on_overflow=self._overflowed, clock=clock, limiter=limiter, verifier=self.verifier
        )
        self.queue.registered = registry
        self.told = RefusalLog()  # the validator's and the queue's refusals, told at a bounded rate
        self._folded: dict[str, int] = {}  # the queue's refusal counts already in validator.counts
        self.sampler = RowSampler()  # which rejected readings get a readings.csv row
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

    def _keep(self, reason: str, t_s: float) -> bool:
        """Whether a rejected row for `reason` goes into readings.csv (the sampler's rule; every
        one is counted all the same)."""
        return self.sampler.keep(reason, t_s)

    def _reject(self, t_s: float, item: object, reason: str) -> None:
        """One rejected item: told at a bounded rate, its row kept when sampled."""
        key = reason.split(":")[0]
        self.told.add(key)
        if self._keep(key, t_s):
            self.run.reading(t_s, item, "rejected", reason)

    def _overflowed(self, item: Item) -> None:
        """A reading the full queue refused, counted and logged as rejected (sampled)."""
        self.validator.counts["overflow"] += 1
        self._reject(self.t, item, "overflow")

    def _fold_refusals(self, t_s: float) -> None:
        """The queue's refusals (rate, auth) into the counts, and their samples into the log."""
        counts = self.validator.counts
        for reason, n in self.queue.refusals.counts.items():
            new = n - self._folded.get(reason, 0)
            if new:
                counts[reason] += new
                self._folded[reason] = n
        for t, r in self.queue.drain_refused():  # sampled by the queue already
            why = f"{r.reason}: {r.why}".rstrip(": ")
            self.run.reading(t_s if t is None else t, _RefusedRow(r.raw), "rejected", why)

    def ingest(self, t_s: float) -> ReadingBatch:
        """Validate everything queued as received at mission time t_s (replay: the recorded
        receive time) and log every item with its verdict; the accepted readings on the mission
        clock."""
        return self.validate(t_s, self.queue.drain())

    def validate(self, t_s: float, items: Sequence[Item]) -> ReadingBatch:
        """Validate `items` as received at t_s, log each with its verdict, and hand back the
        accepted ones on the mission clock (the estimator then needs no offset of its own)."""
        winds = [x for x in items if isinstance(x, WindReading)]
        if winds:
            self._winds(t_s, winds)
        pest = [x for x in items if not isinstance(x, Malformed | WindReading)]
        checked = self.validator.check(pest, t_s)
        for x in items:
            if isinstance(x, Malformed):
                self.validator.counts["malformed"] += 1
                self._reject(t_s, x, f"malformed: {x.reason}")
        for r in checked.accepted:
            self.run.reading(t_s, r, "accepted")
        for bad, why in checked.rejected:
            self._reject(t_s, bad, why)
        self._fold_refusals(t_s)
        if items:
            self.run.flush_readings()
        for listener in self.listeners:
            try:
                listener(checked.accepted, checked.rejected)
            except Exception:  # a watcher (the live map) never stops the flight
                log.exception("a readings listener failed at t = %.1f s", t_s)
        return checked.on_mission_clock()

    def _winds(self, t_s: float, winds: list[WindReading]) -> None:
        """Validate the weather stations' readings received at t_s, log each with its verdict and
        keep the accepted ones' winds at their mission times."""
        checked = self.validator.check(winds, t_s)
        refused = {id(bad) for bad, _ in checked.rejected}
        kept = [w for w in winds if id(w) not in refused]
        for w, t_mission in zip(kept, checked.t_mission_s, strict=True):
            self.winds.add(w.sensor, t_mission, w.wind_m_s, w.wind_from_deg)
            self.run.reading(t_s, w, "accepted")
        for bad, why in checked.rejected:
            self._reject(t_s, bad, why)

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
        self._fold_refusals(t_s)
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
