"""A loopback relay between a MAVLink library that owns its own sockets (MAVSDK) and the vehicle.

MAVSDK gives no access to the raw frames nor to signing, so the PX4 link puts this relay in the
middle: MAVSDK talks UDP to ``127.0.0.1:<port>``, the relay forwards every frame to the vehicle
over any of our transports and back, writing each to the .tlog on the way, signing if asked, and
noting when the vehicle was last heard (the link state). Frames from the vehicle also go to
``frame_listeners`` (raw bytes as received: the service's ``--gcs-out`` forward).
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from cropduster.link.codec import FrameParser, SigningConfig, new_mavlink, setup_signing
from cropduster.link.tlog import VehicleTlog
from cropduster.link.transport import Endpoint, UdpTransport, make_transport, parse_connection


class FrameRelay:
    """Frames both ways between a local UDP port and ``connection``, each logged to ``tlog``.

    With ``signing_key`` the relay does the MAVLink 2 signing MAVSDK's API cannot: frames to the
    vehicle are re-encoded signed (same source ids), frames from it must verify (others are
    counted in ``rejected_signature`` and go nowhere) and reach MAVSDK unsigned."""

    def __init__(
        self,
        connection: str,
        tlog: Path | None = None,
        on_vehicle: Callable[[], None] | None = None,
        signing_key: bytes | None = None,
    ) -> None:
        self.vehicle = make_transport(parse_connection(connection), self._from_vehicle)
        self.local = UdpTransport(Endpoint("udpin", "127.0.0.1", 0), self._from_local)  # MAVSDK's side
        self.tlog = VehicleTlog(tlog) if tlog is not None else None
        self.on_vehicle = on_vehicle  # called for every valid frame from the vehicle
        self.frame_listeners: list[Callable[[bytes], None]] = []  # each valid frame from it, raw
        self.signing = signing_key is not None
        self._to_vehicle = new_mavlink(0, 0)  # encoder of frames to the vehicle (and its parser)
        if signing_key is not None:
            setup_signing(self._to_vehicle, SigningConfig(bytes(signing_key)))
        self._to_local = new_mavlink(0, 0)
        self._from_v = FrameParser(self._to_vehicle)
        self._from_l = FrameParser(new_mavlink(0, 0))

    @property
    def rejected_signature(self) -> int:
        """Frames from the vehicle that failed the signature check."""
        return self._from_v.stats.bad["signature"]

    async def start(self) -> str:
        """Open both sides; returns the MAVSDK URL of the local side."""
        await self.vehicle.open()
        await self.local.open()
        return f"udpout://127.0.0.1:{self.local.local_port}"

    @staticmethod
    def _encode(mav: mavlink.MAVLink, m: mavlink.MAVLink_message) -> bytes:
        """``m`` re-encoded by ``mav`` (signed if it signs) under its original source ids."""
        mav.srcSystem, mav.srcComponent = m.get_srcSystem(), m.get_srcComponent()
        mav.send(m)
        frame: bytes = mav.file.take()
        return frame

    def _from_vehicle(self, data: bytes) -> None:
        """Frames from the vehicle: logged, listeners fed, passed on to MAVSDK."""
        for m in self._from_v.feed(data):
            raw = bytes(m.get_msgbuf())
            if self.tlog is not None:
                self.tlog.write(raw)
                if m.get_type() == "HEARTBEAT" and m.type != 6:
                    self.tlog.known(m.get_srcSystem())  # names run/vehicle-{sysid}.tlog
            if self.on_vehicle is not None:
                self.on_vehicle()
            for listener in self.frame_listeners:
                listener(raw)
            self.local.send(self._encode(self._to_local, m) if self.signing else raw)

    def _from_local(self, data: bytes) -> None:
        """Frames from MAVSDK: signed if asked, logged, sent to the vehicle."""
        for m in self._from_l.feed(data):
            frame = self._encode(self._to_vehicle, m) if self.signing else bytes(m.get_msgbuf())
            if self.tlog is not None:
                self.tlog.write(frame)
            self.vehicle.send(frame)

    async def close(self) -> None:
        """Close both sides and the tlog."""
        await self.local.close()
        await self.vehicle.close()
        if self.tlog is not None:
            self.tlog.close()
