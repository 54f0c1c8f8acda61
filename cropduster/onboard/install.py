"""A guard already installed, as a crew leaves its drones between jobs: the script in each
emulated vehicle's scripts/ folder and SCR_ENABLE 1 among its boot parameters (both persist on a
real autopilot: the SD card and the parameter storage). `cropduster demo` starts its emulator
so; `fly` then finds the script in place (same CRC: nothing uploaded, no reboot) and only writes
the mission's CDG_* parameters."""

from __future__ import annotations

from pathlib import Path

from cropduster.onboard import SCRIPT_NAME, SCRIPT_PATH


def preinstall(workdir: Path, vehicles: int, parm: Path) -> Path:
    """Put the script into ``workdir``/vehicle-n/scripts for n = 1..``vehicles`` (the emulator's
    --workdir layout) and write ``workdir``/guard.parm: ``parm``'s lines plus SCR_ENABLE 1; its
    path (the emulator's --params)."""
    data = SCRIPT_PATH.read_bytes()
    for n in range(1, vehicles + 1):
        scripts = workdir / f"vehicle-{n}" / "scripts"
        scripts.mkdir(parents=True, exist_ok=True)
        (scripts / SCRIPT_NAME).write_bytes(data)
    out = workdir / "guard.parm"
    out.write_text(parm.read_text(encoding="utf-8").rstrip("\n") + "\nSCR_ENABLE 1\n", encoding="utf-8")
    return out
