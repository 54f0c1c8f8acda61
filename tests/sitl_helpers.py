"""Start and stop real ArduCopter SITL for the opt-in tests (ARDUCOPTER_SITL names the binary;
run inside `unshare -n`, as SITL listens on every interface). One place for its command line."""

from __future__ import annotations

import asyncio
import subprocess
import time
from collections.abc import Sequence
from pathlib import Path

from cropduster.link.ardupilot import ArduPilotLink
from cropduster.link.vehicle import LinkConfig

HOME = "41.98702,-93.63125,300,0"  # lat, lon, alt (m), heading: the tests' home
PORT = 5760  # SITL's first TCP port (-I0); the second, 5762, serves an observer


def start_sitl(
    binary: str | Path, workdir: Path, *, speedup: float, home: str = HOME, defaults: Sequence[Path] = ()
) -> subprocess.Popen:
    """SITL from a wiped EEPROM (-w) with its copter.parm plus `defaults`, logging to
    workdir/sitl.log (appended: a test may start it twice); 1 s to open its ports."""
    binary = Path(binary)
    parms = ",".join(str(p) for p in (binary.parent / "copter.parm", *defaults))
    cmd = [
        str(binary),
        "-w",
        "--model",
        "+",
        "--speedup",
        f"{speedup:g}",
        "--defaults",
        parms,
        "-I0",
        "--home",
        home,
    ]
    with open(workdir / "sitl.log", "ab") as log:  # the child keeps its own descriptor
        proc = subprocess.Popen(cmd, cwd=workdir, stdout=log, stderr=subprocess.STDOUT)
    time.sleep(1.0)
    return proc


def stop_sitl(proc: subprocess.Popen) -> None:
    proc.terminate()
    try:
        proc.wait(10)
    except subprocess.TimeoutExpired:
        proc.kill()


async def connect_retrying(cfg: LinkConfig, timeout_s: float = 30.0) -> ArduPilotLink:
    """An ArduPilotLink to SITL, retried every 0.5 s for `timeout_s` wall seconds while it boots
    (its TCP port opens before it answers)."""
    end = time.monotonic() + timeout_s
    while True:
        link = ArduPilotLink(cfg)
        try:
            await link.connect()
            return link
        except Exception:
            await link.close()
            if time.monotonic() > end:
                raise
            await asyncio.sleep(0.5)


def mesh_readings(path: Path, t_end: float) -> Path:
    """A readings CSV: a 12 x 9 mesh over the field, every 2 s, pest everywhere (the law sprays)."""
    rows = ["sensor,t,x_m,y_m,value"]
    for k in range(int(t_end / 2) + 1):
        for j in range(9):
            for i in range(12):
                rows.append(f"{j * 12 + i},{2.0 * k},{5 + 10 * i},{5 + 10 * j},{2.0 + 0.1 * i}")
    path.write_text("\n".join(rows) + "\n")
    return path
