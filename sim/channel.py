"""One client connection as a vehicle sees it: where its replies go (``send``), its stream
scheduler and its mission transfers. Transports (sim/tcp.py, sim/testing.py) subclass it."""

from __future__ import annotations

from cropduster_sim.mission_proto import MissionTransfers
from cropduster_sim.streams import StreamScheduler


class Channel:
    """A client: ``send(msg)`` is provided by the transport."""

    def __init__(self) -> None:
        self.scheduler = StreamScheduler()
        self.transfers: MissionTransfers | None = None

    @property
    def streams(self) -> dict[int, list[float]]:
        """msg id -> [interval_s, next_due_t] (the scheduler's table)."""
        return self.scheduler.table

    def send(self, msg: object) -> None:  # pragma: no cover - replaced by transports
        raise NotImplementedError
