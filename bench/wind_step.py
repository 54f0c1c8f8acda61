"""The WIND estimate's answer to a step of SIM_WIND_SPD, on ArduCopter SITL or the emulator: hover
at 10 m in 2 m/s from 270 (SIM_WIND_T 1, no turbulence, drag fusion on), step to 6 m/s, and print
the link's WIND speed each second after the step and the times it crossed 10 / 63 / 90 % of the
step (the emulator: a first-order lag of SIM_WIND_TC, 5 s: 0.5 / 5.0 / 11.5 s).

Start the vehicle first (TCP 5760), SITL inside a private network namespace, with the drag
coefficients of tests/weather/test_wind_sitl.py in a defaults file:

    unshare -n bash -c 'ip link set lo up; "$ARDUCOPTER_SITL" -w --model + --speedup 5 \\
        --defaults "$(dirname "$ARDUCOPTER_SITL")"/copter.parm,wind.parm -I0 \\
        --home 41.98702,-93.63125,300,0 & python bench/wind_step.py --speedup 5'
    cropduster-sim --speedup 5 & python bench/wind_step.py --speedup 5
"""

from __future__ import annotations

import argparse
import asyncio
import math
import sys
import time
from pathlib import Path

from cropduster.geo import GeoOrigin
from cropduster.link.vehicle import LinkConfig

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # the repository's tests package
from tests.sitl_helpers import connect_retrying  # noqa: E402

HOME = GeoOrigin(41.98702, -93.63125, 300.0)
BEFORE, AFTER = 2.0, 6.0  # m/s


async def run(conn: str, speedup: float, settle_s: float, after_s: float) -> list[tuple[float, float]]:
    """(vehicle s since the step, WIND speed m/s), sampled each vehicle second."""
    link = await connect_retrying(LinkConfig(conn, origin=HOME, speedup=speedup))
    try:
        await link.prepare()
        for name, value in (("SIM_WIND_SPD", BEFORE), ("SIM_WIND_DIR", 270.0), ("SIM_WIND_TURB", 0.0)):
            await link.set_param(name, value)
        await link.arm_and_takeoff(10.0)
        await asyncio.sleep(settle_s / speedup)
        await link.set_param("SIM_WIND_SPD", AFTER)
        t0, out = time.monotonic(), []
        while (time.monotonic() - t0) * speedup < after_s:
            await asyncio.sleep(1.0 / speedup)
            w = link.state.wind_m_s
            if w is not None:
                out.append(((time.monotonic() - t0) * speedup, math.hypot(*w)))
        await link.finish("land")
        return out
    finally:
        await link.close()


def main() -> None:
    """Fly the step and print the answer."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--vehicle", default="tcp:127.0.0.1:5760")
    ap.add_argument("--speedup", type=float, default=5.0)
    ap.add_argument("--settle-s", type=float, default=40.0)
    ap.add_argument("--after-s", type=float, default=40.0)
    a = ap.parse_args()
    rows = asyncio.run(run(a.vehicle, a.speedup, a.settle_s, a.after_s))
    print("t after step (s)  WIND speed (m/s)")
    for t, s in rows[:: max(1, len(rows) // 40)]:
        print(f"{t:16.1f}  {s:16.2f}")
    for share in (0.1, 0.63, 0.9):
        level = BEFORE + share * (AFTER - BEFORE)
        t = next((t for t, s in rows if s >= level), math.nan)
        print(f"{share:.0%} of the step ({level:.2f} m/s) at {t:.1f} s")


if __name__ == "__main__":
    main()
