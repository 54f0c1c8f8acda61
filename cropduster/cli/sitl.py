"""ArduCopter SITL instances for `cropduster demo --sitl`: one process per drone, instance i
(`-I i`: primary TCP 5760 + 10 i, observer 5762 + 10 i), its own system id, its home at the
drone's start point, the spray-drone parameters (docs/autopilot-notes.md#arducopter-ports-and-ids).

Each runs in its own folder under the run directory (SITL writes eeprom.bin and logs where it
starts) from a wiped EEPROM (-w), with the binary's copter.parm when one lies beside it (as
ArduPilot's autotest ships it beside the binary), then sim/params/spray-drone.parm, then the
instance's id. SITL boots once a client connects to its primary port. Beside them,
`cropduster world` runs as a process on their observer ports (start_world, stop_world).
"""

from __future__ import annotations

import contextlib
import os
import signal
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

from cropduster.config import Mission
from cropduster.errors import ConfigError, CropdusterError

__all__ = ["SitlTeam", "PRIMARY_PORT", "OBSERVER_PORT", "start_world", "stop_world"]

PRIMARY_PORT, OBSERVER_PORT = 5760, 5762  # of instance 0; instance i adds 10 i


@dataclass
class SitlTeam:
    """N SITL processes for a mission's first N drones; ``start()``, then ``stop()``."""

    binary: Path
    mission: Mission
    workdir: Path
    speedup: float
    spray_parm: Path

    def __post_init__(self) -> None:
        if not self.binary.is_file():
            raise ConfigError("--sitl", str(self.binary), "no such SITL binary")
        if self.mission.field.origin is None:
            raise ConfigError("field.origin", None, "SITL needs the field's geodetic origin")
        self.procs: list[subprocess.Popen[bytes]] = []

    @property
    def count(self) -> int:
        return int(self.mission.vehicles.count)

    def primary(self) -> list[str]:
        """The planner's connections, one per drone."""
        return [f"tcp:127.0.0.1:{PRIMARY_PORT + 10 * i}" for i in range(self.count)]

    def observer(self) -> list[str]:
        """The world's connections (each instance's second port), one per drone."""
        return [f"tcp:127.0.0.1:{OBSERVER_PORT + 10 * i}" for i in range(self.count)]

    def home(self, i: int) -> str:
        """`--home lat,lon,alt,heading` of drone i: its start point (vehicles.initial_m)."""
        origin = self.mission.field.origin
        assert origin is not None
        x, y = (float(v) for v in self.mission.vehicles.initial_m[i])
        lat, lon, _ = origin.to_geodetic(x, y, 0.0)
        return f"{lat:.8f},{lon:.8f},{origin.alt_m:g},0"

    def command(self, i: int) -> list[str]:
        """SITL's command line for instance i (its id file written into its folder)."""
        d = self.workdir / f"sitl-{i}"
        d.mkdir(parents=True, exist_ok=True)
        ident = d / "identity.parm"
        ident.write_text(f"MAV_SYSID {i + 1}\n")  # SYSID_THISMAV before 4.7
        parms = [p for p in (self.binary.parent / "copter.parm",) if p.is_file()]
        parms += [self.spray_parm, ident]
        return [
            str(self.binary.resolve()),
            "-w",
            "--model",
            "+",
            "--speedup",
            f"{self.speedup:g}",
            "--defaults",
            ",".join(str(p.resolve()) for p in parms),
            f"-I{i}",
            "--home",
            self.home(i),
        ]

    def start(self) -> None:
        """Start every instance (their output in sitl-i/sitl.log)."""
        for i in range(self.count):
            d = self.workdir / f"sitl-{i}"
            cmd = self.command(i)
            with open(d / "sitl.log", "wb") as log:  # the child keeps its own descriptor
                try:
                    self.procs.append(subprocess.Popen(cmd, cwd=d, stdout=log, stderr=subprocess.STDOUT))
                except OSError as exc:
                    self.stop()
                    raise ConfigError(
                        "--sitl", str(self.binary), f"cannot run: {exc.strerror or exc}"
                    ) from None

    def failed(self) -> str | None:
        """A line naming the first instance that exited, else None."""
        for i, p in enumerate(self.procs):
            if p.poll() is not None:
                return f"SITL instance {i} exited ({p.returncode}); see sitl-{i}/sitl.log"
        return None

    def stop(self) -> None:
        """Terminate every instance (killed after 10 s)."""
        stop_all(self.procs)


def start_world(
    mission: Path, overrides: tuple[str, ...], observe: list[str], port: int, speedup: float, out: Path
) -> subprocess.Popen[str]:
    """`cropduster world` as a process (its output in out/world.log); it connects once the
    SITL instances have booted, retrying until then."""
    out.mkdir(parents=True, exist_ok=True)
    cmd = [
        sys.executable,
        "-m",
        "cropduster",
        "world",
        str(mission),
        "--sensors-out",
        f"udp:127.0.0.1:{port}",
        "--speedup",
        f"{speedup:g}",
        "--out",
        str(out),
        "--connect-timeout",
        "300",
    ]
    for o in overrides:
        cmd += ["--set", o]
    for c in observe:
        cmd += ["--observe", c]
    with open(out / "world.log", "w") as log:  # the child keeps its own descriptor
        return subprocess.Popen(
            cmd, stdout=log, stderr=subprocess.STDOUT, text=True, env=dict(os.environ, PYTHONUNBUFFERED="1")
        )


def stop_world(proc: subprocess.Popen[str], out: Path) -> None:
    """SIGINT (the world writes its run directory), killed after 60 s; a CropdusterError with
    its last line when it failed."""
    if proc.poll() is None:
        proc.send_signal(signal.SIGINT)
        try:
            proc.wait(60)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
    if proc.returncode != 0:
        lines = (out / "world.log").read_text().strip().splitlines()
        raise CropdusterError(
            f"the world exited with {proc.returncode}: {lines[-1] if lines else 'no output'}"
        )


def stop_all(procs: list[subprocess.Popen]) -> None:
    """Terminate every process of a SITL team, killing one that has not ended after 10 s."""
    for p in procs:
        if p.poll() is None:
            p.terminate()
    for p in procs:
        try:
            p.wait(10)
        except subprocess.TimeoutExpired:
            p.kill()
            with contextlib.suppress(subprocess.TimeoutExpired):
                p.wait(5)
