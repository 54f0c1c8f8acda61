"""Telemetry forwarding to a ground station (``cropduster fly --gcs-out``): every raw frame each
vehicle link receives goes out on one transport, as received, so a GCS (QGroundControl,
MAVProxy) watches the team the planner flies."""

from __future__ import annotations

import contextlib
import logging
from collections.abc import Iterable

from cropduster.link.transport import Endpoint, Transport, make_transport
from cropduster.link.vehicle import VehicleLink

__all__ = ["GcsForward"]

log = logging.getLogger(__name__)


class GcsForward:
    """One outgoing transport fed by the links' ``frame_listeners`` (nothing read back)."""

    def __init__(self, endpoint: Endpoint) -> None:
        self.endpoint = endpoint
        self.transport: Transport = make_transport(endpoint, lambda data: None)

    async def open(self, links: Iterable[VehicleLink]) -> None:
        """Open the transport (LinkError if it cannot be) and forward every link's frames."""
        await self.transport.open()
        for link in links:
            link.frame_listeners.append(self.transport.send)
        log.info("forwarding telemetry to %s", self.endpoint)

    async def close(self) -> None:
        """Close the transport (never raises)."""
        with contextlib.suppress(Exception):
            await self.transport.close()
