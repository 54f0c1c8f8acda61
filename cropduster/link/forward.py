"""Telemetry forwarding to a ground station (``cropduster fly --gcs-out``): every raw frame each
vehicle link receives goes out on one transport, as received, so a GCS (QGroundControl,
MAVProxy) watches the team the planner flies.

At the stop the forward hands over (``hand_over``): the links stay open until each vehicle's
HEARTBEAT showing its final mode (RTL, LAND) has gone out a few times, not once. A datagram can
be lost (a GCS that lags behind the stream fills its socket buffer), and a GCS that missed the
only one would show the mode before the stop for a drone that is coming down.
"""

from __future__ import annotations

import asyncio
import contextlib
import functools
import logging
from collections.abc import Iterable

from cropduster.link.connect import heartbeat_autopilot_field
from cropduster.link.transport import Endpoint, Transport, make_transport
from cropduster.link.vehicle import VehicleLink

__all__ = ["GcsForward"]

log = logging.getLogger(__name__)


class GcsForward:
    """One outgoing transport fed by the links' ``frame_listeners`` (nothing read back)."""

    def __init__(self, endpoint: Endpoint) -> None:
        self.endpoint = endpoint
        self.transport: Transport = make_transport(endpoint, lambda data: None)
        self.beats: list[int] = []  # per link: its vehicle's HEARTBEATs forwarded

    async def open(self, links: Iterable[VehicleLink]) -> None:
        """Open the transport (LinkError if it cannot be) and forward every link's frames."""
        await self.transport.open()
        links = list(links)
        self.beats = [0] * len(links)
        for i, link in enumerate(links):
            link.frame_listeners.append(self.transport.send)
            link.frame_listeners.append(functools.partial(self._beat, i))
        log.info("forwarding telemetry to %s", self.endpoint)

    def _beat(self, i: int, frame: bytes) -> None:
        """Count a HEARTBEAT of link `i`'s vehicle (an autopilot's, not a GCS's)."""
        if heartbeat_autopilot_field(frame) is not None:
            self.beats[i] += 1

    async def hand_over(self, beats: int, timeout_wall_s: float) -> None:
        """Return once every link has forwarded `beats` more HEARTBEATs of its vehicle than
        now, or after `timeout_wall_s` (a vehicle no longer heard)."""
        loop = asyncio.get_running_loop()
        want = [b + beats for b in self.beats]
        end = loop.time() + timeout_wall_s
        while any(b < w for b, w in zip(self.beats, want, strict=True)) and loop.time() < end:
            await asyncio.sleep(min(0.02, timeout_wall_s / 10))

    async def close(self) -> None:
        """Close the transport (never raises)."""
        with contextlib.suppress(Exception):
            await self.transport.close()
