"""What an emulator run is: ``EmulatorConfig`` (everything the CLI can set, checked on
construction), the default home, and the loopback rule for the addresses it serves and sends to."""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

from cropduster.geo import GeoOrigin

DEFAULT_HOME = GeoOrigin(-35.363262, 149.165237, 584.0)  # ArduPilot SITL's default home


@dataclass(frozen=True)
class EmulatorConfig:
    """Everything the CLI can set. ``base_port=0`` picks ephemeral ports (one per vehicle)."""

    vehicles: int = 1
    home: GeoOrigin = DEFAULT_HOME
    speedup: float = 1.0
    host: str = "127.0.0.1"
    base_port: int = 5760
    signing_key: bytes | None = None
    drop: float = 0.0
    latency_ms: float = 0.0
    autopilot: str = "ardupilot"
    boot_s: float = 41.0  # ArduCopter 4.7 SITL: EKF usable ~41 s after the first client
    params: tuple[tuple[str, float], ...] = ()  # (NAME, value) applied at boot (--params)
    tick_s: float | None = None  # wall seconds between ticks; None: one physics step per tick
    spacing_m: float = 5.0  # vehicles without a mission start this far apart (east)
    starts_ne_m: tuple[tuple[float, float], ...] = ()  # per-vehicle start offsets (N, E) from home
    log_dir: Path | None = None
    seed: int = 0
    second_port: bool = True  # with a fixed base port, also serve base + 10 i + 2 (as SITL)
    allow_remote: bool = False  # serve on a non-loopback address only when asked explicitly
    scripting: bool = True  # ArduPilot vehicles run Lua (as SITL, built with scripting)
    workdir: Path | None = None  # vehicle n's folder is workdir/vehicle-n (None: a temporary one)

    def __post_init__(self) -> None:
        if not (isinstance(self.vehicles, int) and 1 <= self.vehicles <= 250):
            raise ValueError(f"vehicles = {self.vehicles!r}: must be an integer in 1..250")
        if not (math.isfinite(self.speedup) and self.speedup > 0):
            raise ValueError(f"speedup = {self.speedup!r}: must be > 0")
        if not (0 <= self.base_port <= 65535 - 10 * self.vehicles):
            raise ValueError(f"base_port = {self.base_port!r}: leaves no room for {self.vehicles} vehicles")
        if not 0.0 <= self.drop < 1.0:
            raise ValueError(f"drop = {self.drop!r}: must be a probability in [0, 1)")
        if not (math.isfinite(self.latency_ms) and self.latency_ms >= 0):
            raise ValueError(f"latency_ms = {self.latency_ms!r}: must be >= 0")
        if self.autopilot not in ("ardupilot", "px4"):
            raise ValueError(f"autopilot = {self.autopilot!r}: must be 'ardupilot' or 'px4'")
        if self.signing_key is not None and len(self.signing_key) != 32:
            raise ValueError("signing_key: must be 32 bytes")
        check_loopback(self.host, self.allow_remote, "host")
        if self.starts_ne_m and len(self.starts_ne_m) != self.vehicles:
            raise ValueError(f"starts_ne_m: {len(self.starts_ne_m)} offsets for {self.vehicles} vehicles")


def check_loopback(host: str, allow_remote: bool, name: str) -> str:
    """Resolve ``host`` once to a numeric IPv4 address; refuse one that is not loopback unless
    ``allow_remote`` (traffic must not leave the machine by accident)."""
    import ipaddress
    import socket

    try:
        addr = str(socket.getaddrinfo(host, None, socket.AF_INET, socket.SOCK_STREAM)[0][4][0])
    except (OSError, UnicodeError) as exc:
        raise ValueError(f"{name} = {host!r}: cannot resolve ({exc})") from None
    if not allow_remote and not ipaddress.ip_address(addr).is_loopback:
        raise ValueError(
            f"{name} = {host!r}: not a loopback address ({addr}); pass "
            "--allow-remote to serve or send beyond this machine"
        )
    return addr
