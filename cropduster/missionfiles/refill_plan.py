"""Where a pre-planned drone's tankfuls begin and end: at the closed loop's own refills
(cropduster.refills, docs/design.md#refills), so a sortie ends landed at the drone's refill
station and the next takes off from it when the simulated crew refilled it, with the queue the
simulation waited in; without a station refill, one sortie per `plan.tank` as before.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from cropduster.controller_io import Event, EventKind

__all__ = ["Visit", "Span", "VisitLog", "fill_spans", "per_fill_release"]

LAND_REASON = "at the refill station"  # cropduster.refills: the LAND at the tender
TAKEOFF_REASON = "refilled"  # and the take-off, full again


@dataclass(frozen=True)
class Visit:
    """One simulated refill of a drone: the flight's sample where it was sent to LAND at its
    station, the sample of its take-off full again (None: still down at the end), and the
    seconds it had queued for the tender before this landing."""

    land_k: int
    takeoff_k: int | None
    queue_s: float


@dataclass(frozen=True)
class Span:
    """One fill's part of a flight, samples a..b: whether it takes off from the station (after a
    refill) and whether it ends landed there (a refill follows), with that refill's queue (s)."""

    a: int
    b: int
    from_station: bool
    to_station: bool
    queue_s: float = 0.0


class VisitLog:
    """The closed loop's station refills per drone, read from its step events as they come."""

    def __init__(self, n: int) -> None:
        self.visits: list[list[Visit]] = [[] for _ in range(n)]
        self._queued = np.zeros(n)  # each drone's queue total at its last landing

    def step(self, k: int, actions: Sequence[Event], queue_s: np.ndarray | None) -> None:
        """The events of the step whose end is flight sample k; `queue_s` the crew's totals."""
        for a in actions:
            i = int(a.vehicle)
            if a.kind is EventKind.LAND and a.reason == LAND_REASON:
                total = float(queue_s[i]) if queue_s is not None else 0.0
                self.visits[i].append(Visit(k, None, total - float(self._queued[i])))
                self._queued[i] = total
            elif a.kind is EventKind.TAKEOFF and a.reason == TAKEOFF_REASON and self.visits[i]:
                last = self.visits[i][-1]
                if last.takeoff_k is None:
                    self.visits[i][-1] = Visit(last.land_k, k, last.queue_s)


def fill_spans(visits: list[Visit], last: int) -> list[Span]:
    """A drone's flight up to sample `last` (its last spray) cut at its refills: the samples of
    each fill, a fill ending at the station only when a later one sprays (else it ends at
    `last`, and the plan returns it home)."""
    spans: list[Span] = []
    a, from_station = 0, False
    for v in visits:
        if v.land_k >= last or v.takeoff_k is None or v.takeoff_k >= last:
            break
        spans.append(Span(a, v.land_k, from_station, True, v.queue_s))
        a, from_station = v.takeoff_k, True
    spans.append(Span(a, last, from_station, False))
    return spans


def per_fill_release(step_release: np.ndarray, visits: list[Visit]) -> np.ndarray:
    """Each step's cumulative release since the drone's last refill (its take-off full)."""
    out = np.cumsum(step_release)
    for v in visits:
        if v.takeoff_k is not None and v.takeoff_k < len(out):
            base = out[v.takeoff_k - 1] if v.takeoff_k > 0 else 0.0
            out[v.takeoff_k :] -= base
    return out
