"""Preparing one vehicle's pump guard, the sequence `cropduster prepare` (and `fly`, unless the
guard already runs with the right hash) performs through a link that offers `GuardVehicle`:

1. upload pump_guard.lua into the scripts folder by MAVLink FTP (nothing is sent when the
   vehicle's copy has the same CRC; a corrupted upload is refused, see `FtpClient.upload`);
2. when scripting is off (SCR_ENABLE != 1), the script changed, or no guard reports: set
   SCR_ENABLE = 1 and reboot (scripts load at boot only) -- never while armed;
3. wait for the guard's CDG_* parameters to exist (it adds them in its first runs), then write
   every CDG_* value, PARAM_BATCH at a time, unless the guard already reports this
   configuration's hash;
4. wait for the guard to report that hash (NAMED_VALUE_FLOAT CDG_HHI/HLO or its announcement).

Any failure is a `GuardError` whose message is one line naming the vehicle.
"""

from __future__ import annotations

import asyncio
from dataclasses import dataclass
from typing import Protocol

from cropduster.onboard import SCRIPT_NAME, SCRIPT_PATH
from cropduster.onboard.config import MAX_VERTICES, GuardConfig, float32, vertex_names
from cropduster.onboard.ftp import FtpChannel, FtpClient, FtpError
from cropduster.onboard.monitor import ALIVE_S, GuardMonitor

LAST_PARAM = vertex_names(MAX_VERTICES - 1)[1]  # the guard adds this one last (CDG_W31E)
PARAM_BATCH = 16  # PARAM_SETs in flight at once (each confirmed by its own PARAM_VALUE)


class GuardError(RuntimeError):
    """A vehicle whose guard could not be made to run (one line, naming the vehicle)."""


class GuardVehicle(Protocol):
    """What preparing the guard needs of a vehicle link."""

    name: str  # how messages name the vehicle, e.g. "vehicle 1"
    ftp: FtpChannel
    monitor: GuardMonitor  # fed by the link with the vehicle's STATUSTEXT and NAMED_VALUE_FLOAT

    def is_armed(self) -> bool:
        """Armed (by the last HEARTBEAT)?"""

    async def get_param(self, name: str) -> float | None:
        """A parameter's value (PARAM_REQUEST_READ), None if the vehicle has no such parameter."""

    async def set_param(self, name: str, value: float) -> None:
        """PARAM_SET, confirmed by the PARAM_VALUE of that name; raises if not confirmed."""

    async def reboot(self) -> None:
        """MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN (param1 = 1); returns once the vehicle is back."""


@dataclass(frozen=True)
class PrepareResult:
    """What preparing did: uploaded the script, rebooted, wrote the parameters."""

    uploaded: bool
    rebooted: bool
    configured: bool


async def prepare_guard(
    v: GuardVehicle,
    cfg: GuardConfig,
    *,
    scripts_dir: str = "scripts",
    script: bytes | None = None,
    timeout_s: float = 30.0,
) -> PrepareResult:
    """Run the module's sequence on one vehicle; GuardError if its guard does not end up
    running ``cfg``."""
    data = SCRIPT_PATH.read_bytes() if script is None else script
    try:
        up = await FtpClient(v.ftp).upload(data, f"{scripts_dir}/{SCRIPT_NAME}")
    except FtpError as exc:
        raise GuardError(f"{v.name}: guard script upload failed: {exc}") from None
    enabled = await v.get_param("SCR_ENABLE") == 1.0
    rebooted = False
    if not enabled or up.uploaded or not await _heard(v.monitor, ALIVE_S):
        if v.is_armed():
            raise GuardError(f"{v.name}: armed: cannot reboot to load the pump guard")
        if not enabled:
            await v.set_param("SCR_ENABLE", 1.0)
        v.monitor.reset()
        await v.reboot()
        rebooted = True
    configured = False
    if not v.monitor.running(cfg.hash):
        if not await _wait_param(v, LAST_PARAM, timeout_s):
            raise GuardError(
                f"{v.name}: no pump guard runs ({LAST_PARAM} never appeared; "
                "is the firmware built with scripting?)"
            )
        items = list(cfg.params.items())
        for k in range(0, len(items), PARAM_BATCH):  # a batch in flight at once, each confirmed
            await asyncio.gather(*(v.set_param(n, float32(x)) for n, x in items[k : k + PARAM_BATCH]))
        configured = True
    if not await v.monitor.wait_running(cfg.hash, timeout_s):
        shown = "none" if v.monitor.hash is None else f"{v.monitor.hash:08X}"
        raise GuardError(f"{v.name}: the pump guard reports configuration {shown}, not {cfg.hash:08X}")
    return PrepareResult(up.uploaded, rebooted, configured)


async def _heard(monitor: GuardMonitor, timeout_s: float, poll_s: float = 0.05) -> bool:
    """Wait for a report from a running guard; False after ``timeout_s``."""
    loop = asyncio.get_running_loop()
    end = loop.time() + timeout_s
    while not monitor.alive():
        if loop.time() >= end:
            return False
        await asyncio.sleep(poll_s)
    return True


async def _wait_param(v: GuardVehicle, name: str, timeout_s: float, poll_s: float = 0.5) -> bool:
    """Poll until the vehicle has parameter ``name``; False after ``timeout_s``."""
    loop = asyncio.get_running_loop()
    end = loop.time() + timeout_s
    while await v.get_param(name) is None:
        if loop.time() >= end:
            return False
        await asyncio.sleep(poll_s)
    return True
