"""The options of one `cropduster fly` run (`ServiceConfig`), checked before anything connects."""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

from cropduster.choices import AtEnd, Autopilot, values
from cropduster.config import Mission
from cropduster.errors import ConfigError
from cropduster.link.transport import resolve_connection
from cropduster.sensors.ingest import SensorSpec
from cropduster.service.crew_confirm import CrewConfirm

__all__ = ["ServiceConfig"]


@dataclass(frozen=True)
class ServiceConfig:
    """One run of the service. Durations in mission seconds unless named wall."""

    mission: Mission
    vehicles: tuple[str, ...]
    out: Path
    sensors: SensorSpec | None = None
    duration_s: float | None = None  # default run.t_end_s
    speedup: float = 1.0
    signing_key: bytes | None = None
    autopilot: str = Autopilot.AUTO  # forced backend; refused if a vehicle's HEARTBEAT says otherwise
    gcs_out: str | None = None
    gcs_sysid: int = 255  # our heartbeat's system id: the vehicles' SYSID_MYGCS / MAV_GCS_SYSID
    queue_size: int = 100_000
    connect_timeout_s: float = 30.0
    ekf_timeout_s: float = 120.0
    at_end: str | None = None  # "rtl" | "land"; default the mission's run.at_end
    figures: bool = True
    # a drone landed out of the planner's control (a failsafe after a link loss) is taken off
    # again when its link is back; without it, it stays out of the coverage, pump off
    relaunch: bool = False
    # the crew confirms each refill on stdin (cropduster.service.crew_confirm; True: its messages
    # logged, or a CrewConfirm the caller made with its own output); False: the tank counts full
    # after vehicles.refill_s landed at the station (the emulator's automatic crew)
    refill_confirm: bool | CrewConfirm = False
    guard: bool = True  # prepare the on-board pump guard (cropduster.service.guard); False: --no-guard
    # Lloyd stops when no goal moves more than this x the field's diagonal (2.5 cm on the demo
    # field; simulate's 1e-6 is 0.25 mm, a precision no drone flies and 3x the iterations)
    lloyd_tol: float = 1e-4

    def __post_init__(self) -> None:
        n = int(self.mission.vehicles.count)
        if len(self.vehicles) != n:
            raise ConfigError(
                "--vehicle",
                list(self.vehicles),
                f"{len(self.vehicles)} given, the mission's [vehicles] has count = {n}"
                " (one --vehicle per drone, in the order of vehicles.initial_m)",
            )
        if not (math.isfinite(self.speedup) and self.speedup > 0):
            raise ConfigError("--speedup", self.speedup, "must be a positive number")
        if self.duration_s is not None and not (math.isfinite(self.duration_s) and self.duration_s > 0):
            raise ConfigError("--duration", self.duration_s, "must be a positive number of seconds")
        if self.at_end is None:
            object.__setattr__(self, "at_end", str(self.mission.run.at_end))
        if self.at_end not in values(AtEnd):
            raise ConfigError("run.at_end", self.at_end, "must be 'rtl' or 'land'")
        if not (isinstance(self.gcs_sysid, int) and 1 <= self.gcs_sysid <= 255):
            raise ConfigError("--gcs-sysid", self.gcs_sysid, "must be an integer in 1..255")

    def check_spellings(self) -> None:
        """Every --vehicle and --gcs-out connection string parses and its host resolves
        (ConfigError naming the first that does not): checked before anything is connected."""
        for opt, conns in (("--vehicle", self.vehicles), ("--gcs-out", (self.gcs_out,))):
            for conn in conns:
                if conn is None:
                    continue
                try:
                    resolve_connection(conn)
                except ValueError as exc:
                    raise ConfigError(opt, conn, str(exc).split(": ", 1)[-1]) from None
