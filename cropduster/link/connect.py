"""Opening a vehicle link: ``open_vehicle`` connects the backend a vehicle's HEARTBEAT names
(or the one ``LinkConfig.autopilot`` forces) and hands back a connected ``VehicleLink``."""

from __future__ import annotations

from cropduster.link.ardupilot import ArduPilotLink
from cropduster.link.px4 import Px4Link
from cropduster.link.vehicle import LinkConfig, VehicleLink


async def _connected(link: VehicleLink) -> VehicleLink:
    """``link`` connected, or closed (its sockets and tasks released) before the error goes up."""
    try:
        await link.connect()
    except BaseException:
        await link.close()
        raise
    return link


async def open_vehicle(cfg: LinkConfig) -> VehicleLink:
    """A connected link of the right backend: forced by ``cfg.autopilot``, else from the
    HEARTBEAT's autopilot field (3 ArduPilot, 12 PX4)."""
    kind = cfg.autopilot
    if kind == "auto":
        link = await _connected(ArduPilotLink(cfg))
        if link.state.autopilot == "ardupilot":
            return link
        await link.close()
        kind = link.state.autopilot
    if kind == "px4":
        return await _connected(Px4Link(cfg))
    return await _connected(ArduPilotLink(cfg))
