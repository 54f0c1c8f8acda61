"""Opening a vehicle link: ``open_vehicle`` connects the backend a vehicle's HEARTBEAT names
(or the one ``LinkConfig.autopilot`` forces) and hands back a connected ``VehicleLink``;
``open_detected`` adds the refusal of a forced backend that the HEARTBEAT contradicts, and
``MavsdkLog`` keeps MAVSDK's own chatter in a file.
"""

from __future__ import annotations

import asyncio
import contextlib
import dataclasses
import logging
import threading
from collections.abc import Callable
from pathlib import Path
from typing import IO

from cropduster.choices import Autopilot
from cropduster.errors import ConfigError
from cropduster.link.ardupilot import ArduPilotLink
from cropduster.link.codec import frame_payload
from cropduster.link.px4 import Px4Link
from cropduster.link.vehicle import LinkConfig, VehicleLink

__all__ = ["MavsdkLog", "heartbeat_autopilot", "heartbeat_autopilot_field", "open_detected", "open_vehicle"]

log = logging.getLogger(__name__)
AUTOPILOT_IDS = {3: Autopilot.ARDUPILOT, 12: Autopilot.PX4}  # HEARTBEAT.autopilot (MAV_AUTOPILOT)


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
    kind: str = cfg.autopilot
    if kind == Autopilot.AUTO:
        link = await _connected(ArduPilotLink(cfg))
        if link.state.autopilot == Autopilot.ARDUPILOT:
            return link
        await link.close()
        kind = link.state.autopilot
    if kind == Autopilot.PX4:
        return await _connected(Px4Link(cfg))
    return await _connected(ArduPilotLink(cfg))


def heartbeat_autopilot_field(frame: bytes) -> int | None:
    """MAV_AUTOPILOT of an autopilot's HEARTBEAT frame (MAVLink 1 or 2), None for any other
    frame or a GCS's (MAV_AUTOPILOT_INVALID 8, MAV_TYPE_GCS 6)."""
    got = frame_payload(frame)
    if got is None or got[0] != 0:
        return None
    payload = got[1].ljust(9, b"\0")  # custom_mode u32, type, autopilot, base_mode, ...
    mav_type, autopilot = payload[4], payload[5]
    return None if mav_type == 6 or autopilot == 8 else autopilot


async def heartbeat_autopilot(link: VehicleLink, timeout_wall_s: float) -> str:
    """The autopilot a connected link's vehicle names in its next HEARTBEAT, read from the raw
    frames ("" if none comes within ``timeout_wall_s``)."""
    got: asyncio.Future[str] = asyncio.get_running_loop().create_future()

    def listen(frame: bytes) -> None:
        """Resolve with the first autopilot HEARTBEAT's autopilot."""
        kind = heartbeat_autopilot_field(frame)
        if kind is not None and not got.done():
            got.set_result(AUTOPILOT_IDS.get(kind, f"autopilot-{kind}"))

    link.frame_listeners.append(listen)
    try:
        return await asyncio.wait_for(got, timeout_wall_s)
    except TimeoutError:
        return ""
    finally:
        link.frame_listeners.remove(listen)


async def open_detected(cfg: LinkConfig, *, before_px4: Callable[[], None] = lambda: None) -> VehicleLink:
    """One vehicle on the backend its HEARTBEAT names (3 ArduPilot, 12 PX4), or the forced
    ``cfg.autopilot``; a forced one that the HEARTBEAT contradicts is refused (ConfigError), one
    the HEARTBEAT does not name is obeyed. A forced px4 is connected at once (no probe link
    first: its heartbeats stopping would look like a lost GCS) and its HEARTBEAT read from the
    frames. ``before_px4`` runs before any PX4 link opens (MAVSDK's log set-up)."""
    forced = cfg.autopilot
    if forced == Autopilot.PX4:
        before_px4()
        link = await open_vehicle(cfg)
        said = await heartbeat_autopilot(link, cfg.wall(cfg.connect_timeout_s))
    else:
        link = await open_vehicle(dataclasses.replace(cfg, autopilot=Autopilot.ARDUPILOT))
        said = link.state.autopilot
    if forced != Autopilot.AUTO and said in (Autopilot.ARDUPILOT, Autopilot.PX4) and said != forced:
        await link.close()
        raise ConfigError(
            "--autopilot", str(forced), f"vehicle {cfg.connection} says {said} in its HEARTBEAT"
        )
    if forced == Autopilot.PX4 or said != Autopilot.PX4:
        return link
    await link.close()  # auto: the PX4 backend for a PX4 HEARTBEAT
    log.info("vehicle %s says px4 in its HEARTBEAT: the PX4 backend", cfg.connection)
    before_px4()
    return await open_vehicle(dataclasses.replace(cfg, autopilot=Autopilot.PX4))


class MavsdkLog:
    """MAVSDK's own log (debug lines by the hundred) to a file, not to our stderr: opened once,
    before the first PX4 link; ``close`` unsubscribes and closes it."""

    def __init__(self, path: Path) -> None:
        self.path = Path(path)
        self._fh: IO[str] | None = None
        self._lock = threading.Lock()

    def open(self) -> None:
        """Subscribe to MAVSDK's log (once; nothing when mavsdk is missing: the PX4 link says so)."""
        if self._fh is not None:
            return
        try:
            from mavsdk import logging as mavsdk_logging
        except ImportError:
            return
        fh = open(self.path, "a", encoding="utf-8")  # noqa: SIM115 (closed by close())
        lock = self._lock

        def write(level: object, message: str, file: str | None, line: int) -> bool:
            """One MAVSDK log line to the file."""
            with lock:
                if not fh.closed:
                    fh.write(f"{getattr(level, 'name', level)} {message}\n")
                    fh.flush()
            return True  # handled: not printed

        mavsdk_logging.log_subscribe(write)
        self._fh = fh

    def close(self) -> None:
        """Unsubscribe and close the file (never raises)."""
        if self._fh is None:
            return
        with contextlib.suppress(Exception):
            from mavsdk import logging as mavsdk_logging

            mavsdk_logging.log_unsubscribe()
        with self._lock:
            self._fh.close()
