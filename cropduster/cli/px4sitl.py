"""PX4 SITL (SIH quadrotor) instances for `cropduster demo --px4-sitl DIR`: one process per
drone, instance i (`-i i`: MAV_SYS_ID i + 1, offboard link UDP 14580 + i -> 14540 + i, GCS link
local port 18570 + i), its home at the drone's start point, its clock at the demo's speedup
(PX4_SIM_SPEED_FACTOR, SIH), the pump on output vehicles.pump_servo (PWM_MAIN_FUNCn = 301, set by
PX4's PX4_PARAM_* environment override) and no flight log (docs/autopilot-notes.md#px4-links).

PX4's init scripts call its modules as `px4-<module>` commands beside the binary, which must be
links to `bin/px4`; a shared folder may hold them as plain files. So each run builds its own
runtime folder: `bin/px4` copied, every `px4-*` a symlink to it, `etc/` linked to DIR's. Each
instance runs in its own working folder under the run directory (parameters, dataman, log/).
"""

from __future__ import annotations

import os
import shutil
import subprocess
from dataclasses import dataclass, field
from pathlib import Path

from cropduster.cli.sitl import stop_all
from cropduster.config import Mission
from cropduster.errors import ConfigError

__all__ = ["Px4Team", "OFFBOARD_PORT", "GCS_LOCAL_PORT", "runtime_folder", "PUMP_FUNCTION"]

OFFBOARD_PORT, GCS_LOCAL_PORT = 14540, 18570  # of instance 0; instance i adds i
PUMP_FUNCTION = 301  # "Peripheral via Actuator Set 1": the output DO_SET_ACTUATOR p1 drives


def runtime_folder(src: Path, dest: Path) -> Path:
    """A runnable copy of the PX4 SITL folder ``src`` in ``dest``: bin/px4 copied, its
    `px4-*` commands as symlinks to it, the other files of bin/ copied, etc/ linked."""
    exe = src / "bin" / "px4"
    if not exe.is_file() or not (src / "etc").is_dir():
        raise ConfigError("--px4-sitl", str(src), "no PX4 SITL here (bin/px4 and etc/)")
    bin_dir = dest / "bin"
    bin_dir.mkdir(parents=True, exist_ok=True)
    shutil.copy2(exe, bin_dir / "px4")
    for f in (src / "bin").iterdir():
        target = bin_dir / f.name
        if f.name == "px4" or target.exists() or target.is_symlink():
            continue
        if f.name.startswith("px4-") and not f.name.endswith(".sh"):
            target.symlink_to("px4")
        else:
            shutil.copy2(f, target)
    etc = dest / "etc"
    if not etc.exists():
        etc.symlink_to((src / "etc").resolve())
    return bin_dir / "px4"


@dataclass
class Px4Team:
    """N PX4 SITL processes for a mission's first N drones; ``start()``, then ``stop()``."""

    folder: Path
    mission: Mission
    workdir: Path
    speedup: float = 1.0
    procs: list[subprocess.Popen[bytes]] = field(default_factory=list)

    def __post_init__(self) -> None:
        if not (self.folder / "bin" / "px4").is_file():
            raise ConfigError("--px4-sitl", str(self.folder), "no PX4 SITL here (bin/px4)")
        if self.mission.field.origin is None:
            raise ConfigError("field.origin", None, "PX4 SITL needs the field's geodetic origin")

    @property
    def count(self) -> int:
        return int(self.mission.vehicles.count)

    def primary(self) -> list[str]:
        """The planner's connections (each instance's offboard link), one per drone."""
        return [f"udpin:127.0.0.1:{OFFBOARD_PORT + i}" for i in range(self.count)]

    def observer(self) -> list[str]:
        """The world's connections: each instance's GCS link, reached at its local port (PX4
        answers the address it last heard from)."""
        return [f"udpout:127.0.0.1:{GCS_LOCAL_PORT + i}" for i in range(self.count)]

    def env(self, i: int) -> dict[str, str]:
        """The environment of instance i: SIH, headless, home at drone i's start point."""
        origin = self.mission.field.origin
        assert origin is not None
        x, y = (float(v) for v in self.mission.vehicles.initial_m[i])
        lat, lon, _ = origin.to_geodetic(x, y, 0.0)
        return dict(
            os.environ,
            PX4_SIM_MODEL="sihsim_quadx",
            PX4_SIMULATOR="sihsim",
            HEADLESS="1",
            PX4_HOME_LAT=f"{lat:.8f}",
            PX4_HOME_LON=f"{lon:.8f}",
            PX4_HOME_ALT=f"{origin.alt_m:g}",
            PX4_SIM_SPEED_FACTOR=f"{self.speedup:g}",
            **{
                f"PX4_PARAM_PWM_MAIN_FUNC{int(self.mission.vehicles.pump_servo)}": str(PUMP_FUNCTION),
                "PX4_PARAM_SDLOG_BACKEND": "0",  # logger not started (etc/init.d/rc.logging)
            },
        )

    def command(self, exe: Path, i: int) -> list[str]:
        """PX4's command line for instance i (daemon mode, its working folder)."""
        wd = self.workdir / f"px4-{i}"
        wd.mkdir(parents=True, exist_ok=True)
        return [str(exe), "-d", "-i", str(i), "-w", str(wd), str(exe.parent.parent / "etc")]

    def start(self) -> None:
        """Build the runtime folder and start every instance (output in px4-i/px4.log)."""
        exe = runtime_folder(self.folder, self.workdir / "runtime")
        for i in range(self.count):
            cmd = self.command(exe, i)
            wd = self.workdir / f"px4-{i}"
            with open(wd / "px4.log", "wb") as log:
                try:
                    self.procs.append(
                        subprocess.Popen(
                            cmd,
                            cwd=wd,
                            env=self.env(i),
                            stdout=log,
                            stderr=subprocess.STDOUT,
                        )
                    )
                except OSError as exc:
                    self.stop()
                    why = f"cannot run: {exc.strerror or exc}"
                    raise ConfigError("--px4-sitl", str(self.folder), why) from None

    def failed(self) -> str | None:
        """A line naming the first instance that exited, else None."""
        for i, p in enumerate(self.procs):
            if p.poll() is not None:
                return f"PX4 instance {i} exited ({p.returncode}); see px4-{i}/px4.log"
        return None

    def stop(self) -> None:
        """Terminate every instance (killed after 10 s)."""
        stop_all(self.procs)
