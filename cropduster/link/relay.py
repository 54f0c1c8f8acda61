"""A loopback relay between a MAVLink library that owns its own sockets (MAVSDK) and the vehicle.

MAVSDK gives no access to the raw frames, so the PX4 link puts this relay in the middle: MAVSDK
talks UDP to ``127.0.0.1:<port>``, the relay forwards every byte to the vehicle over any of our
transports and back, writing each frame to the .tlog on the way and noting when the vehicle was
last heard (the link state).
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

from cropduster.link.codec import FrameParser, new_mavlink
from cropduster.link.tlog import VehicleTlog
from cropduster.link.transport import Endpoint, Transport, make_transport, parse_connection


class FrameRelay:
    """Bytes both ways between a local UDP port and ``connection``; frames logged to ``tlog``."""

    def __init__(self, connection: str, tlog: Path | None = None,
                 on_vehicle: Callable[[], None] | None = None) -> None:
        self.vehicle = make_transport(parse_connection(connection), self._from_vehicle)
        self.local: Transport = make_transport(Endpoint("udpin", "127.0.0.1", 0), self._from_local)
        self.tlog = VehicleTlog(tlog) if tlog is not None else None
        self._parsers = {"in": FrameParser(new_mavlink(0, 0)), "out": FrameParser(new_mavlink(0, 0))}
        self.on_vehicle = on_vehicle  # called whenever the vehicle is heard (the link state)

    async def start(self) -> str:
        """Open both sides; returns the MAVSDK URL of the local side."""
        await self.vehicle.open()
        await self.local.open()
        return f"udpout://127.0.0.1:{self.local.local_port}"

    def _log(self, direction: str, data: bytes) -> None:
        if self.tlog is not None:
            for m in self._parsers[direction].feed(data):
                self.tlog.write(m.get_msgbuf())
                if direction == "in" and m.get_type() == "HEARTBEAT" and m.type != 6:
                    self.tlog.known(m.get_srcSystem())  # names run/vehicle-{sysid}.tlog

    def _from_vehicle(self, data: bytes) -> None:
        if self.on_vehicle is not None:
            self.on_vehicle()
        self._log("in", data)
        self.local.send(data)

    def _from_local(self, data: bytes) -> None:
        self._log("out", data)
        self.vehicle.send(data)

    async def close(self) -> None:
        await self.local.close()
        await self.vehicle.close()
        if self.tlog is not None:
            self.tlog.close()
