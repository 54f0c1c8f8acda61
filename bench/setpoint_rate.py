"""Which setpoint rate flies smoothly: the ArduPilot link streaming a moving virtual vehicle.

A virtual vehicle circles (radius 25 m, 5 m/s, 10 m up) and the link streams its position and
velocity (type_mask 3520) at 1, 2, 4 and 10 Hz; for comparison bare position targets (3576) at
2 and 10 Hz, the stream that made S-curve ArduCopter stall or wobble (ArduPilot issue #17795).
For each, one lap is flown and its steady state (after SETTLE_S) measured from
GLOBAL_POSITION_INT at 10 Hz: tracking error to the virtual vehicle (mean / max), ground speed
(mean, std, min), the share of time below half the commanded speed (stalls), and the RMS rate
of change of the speed (surging).

Run against real ArduCopter SITL (inside a private network namespace; it starts SITL itself)::

    unshare -n bash -c 'ip link set lo up; python bench/setpoint_rate.py \
        --sitl /work/shared/sitl/arducopter --speedup 2'

or against the emulator (``--emulator``; it is not where the stall would show).
"""

from __future__ import annotations

import argparse
import asyncio
import math
import subprocess
import tempfile
import time
from pathlib import Path

from cropduster.geo import GeoOrigin
from cropduster.link.ardupilot import MASK_POS, ArduPilotLink
from cropduster.link.vehicle import LinkConfig, Setpoint

HOME = GeoOrigin(41.98702, -93.63125, 300.0)
R_M, SPEED, ALT = 25.0, 5.0, 10.0
CX, CY = 0.0, 30.0  # circle centre (east, north), m from home
SETTLE_S = 10.0  # measured from here to the end of the lap (steady state)
VARIANTS = [
    ("pos+vel", 1.0),
    ("pos+vel", 2.0),
    ("pos+vel", 4.0),
    ("pos+vel", 10.0),
    ("pos", 2.0),
    ("pos", 10.0),
]


def virtual(t: float) -> Setpoint:
    """The virtual vehicle on the circle at time t (s), counter-clockwise from its east point."""
    w = SPEED / R_M
    a = w * t
    return Setpoint(
        CX + R_M * math.cos(a), CY + R_M * math.sin(a), ALT, -SPEED * math.sin(a), SPEED * math.cos(a), 0.0
    )


async def lap(link: ArduPilotLink, kind: str, hz: float, speedup: float) -> dict[str, float]:
    # go to the start and settle
    await link.hold(virtual(0.0))
    await link.wait_state(
        lambda: math.dist(link.state.position, virtual(0.0).position) < 1.0, 60, "the circle's start"
    )
    await asyncio.sleep(3.0 / speedup)
    link.setpoint_hz = hz
    t0 = time.monotonic()
    period = 2 * math.pi * R_M / SPEED
    samples: list[tuple[float, float, float, float]] = []  # t, error, speed
    last_pos = 0.0
    while True:
        t = (time.monotonic() - t0) * speedup
        if t > period + 3.0:
            break
        sp = virtual(t)
        if kind == "pos+vel":
            link.set_target(sp)
        elif t - last_pos >= 1.0 / hz or last_pos == 0.0:
            link.streaming, link.target = False, sp  # (the watchdog follows the real target)
            link._send_setpoint(sp, MASK_POS)  # bare position targets at `hz`
            last_pos = t
        s = link.state
        if t >= SETTLE_S:  # past the start transient (from rest to 5 m/s behind the target)
            samples.append(
                (t, math.dist((s.x_m, s.y_m), (sp.x_m, sp.y_m)), math.hypot(s.vx_m_s, s.vy_m_s), s.alt_m)
            )
        await asyncio.sleep(0.05 / speedup)
    link.streaming = False
    errs = [e for _, e, _, _ in samples]
    speeds = [v for _, _, v, _ in samples]
    mean_v = sum(speeds) / len(speeds)
    dv = [
        (b[2] - a[2]) / (b[0] - a[0])
        for a, b in zip(samples[::4], samples[4::4], strict=False)
        if b[0] > a[0]
    ]
    return {
        "err_mean_m": sum(errs) / len(errs),
        "err_max_m": max(errs),
        "v_mean": mean_v,
        "v_std": math.sqrt(sum((v - mean_v) ** 2 for v in speeds) / len(speeds)),
        "v_min": min(speeds),
        "stall_pct": 100.0 * sum(v < 0.5 * SPEED for v in speeds) / len(speeds),
        "dv_rms": math.sqrt(sum(x * x for x in dv) / max(1, len(dv))),
        "alt_err_max": max(abs(a - ALT) for *_, a in samples),
    }


async def run(conn: str, speedup: float) -> None:
    cfg = LinkConfig(conn, origin=HOME, speedup=speedup, stream_hz=10.0)
    end = time.monotonic() + 30
    while True:
        link = ArduPilotLink(cfg)
        try:
            await link.connect()
            break
        except Exception:
            await link.close()
            if time.monotonic() > end:
                raise
            await asyncio.sleep(0.5)
    try:
        await link.prepare()
        await link.arm_and_takeoff(ALT)
        print(f"circle r={R_M:g} m at {SPEED:g} m/s, {ALT:g} m; one lap each; speedup {speedup:g}")
        print(
            f"{'setpoints':>9} {'Hz':>5} {'err mean':>9} {'err max':>8} {'v mean':>7} {'v std':>6} "
            f"{'v min':>6} {'stall %':>7} {'dv/dt rms':>9} {'alt err':>7}"
        )
        for kind, hz in VARIANTS:
            r = await lap(link, kind, hz, speedup)
            print(
                f"{kind:>9} {hz:5g} {r['err_mean_m']:9.2f} {r['err_max_m']:8.2f} "
                f"{r['v_mean']:7.2f} {r['v_std']:6.2f} {r['v_min']:6.2f} {r['stall_pct']:7.1f} "
                f"{r['dv_rms']:9.2f} {r['alt_err_max']:7.2f}",
                flush=True,
            )
        await link.finish("land")
    finally:
        await link.close()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sitl", help="ArduCopter SITL binary (run inside unshare -n)")
    ap.add_argument("--emulator", action="store_true", help="fly the emulator instead")
    ap.add_argument("--speedup", type=float, default=1.0)
    ap.add_argument(
        "--variants",
        default=",".join(f"{k}@{h:g}" for k, h in VARIANTS),
        help="comma-separated KIND@HZ, KIND pos+vel or pos (default: all)",
    )
    a = ap.parse_args()
    VARIANTS[:] = [(v.split("@")[0], float(v.split("@")[1])) for v in a.variants.split(",")]
    if a.sitl:
        binary = Path(a.sitl)
        with tempfile.TemporaryDirectory(dir="/tmp") as d, open(Path(d) / "sitl.log", "wb") as out:
            proc = subprocess.Popen(
                [
                    str(binary),
                    "-w",
                    "--model",
                    "+",
                    "--speedup",
                    f"{a.speedup:g}",
                    "--defaults",
                    str(binary.parent / "copter.parm"),
                    "-I0",
                    "--home",
                    f"{HOME.lat_deg},{HOME.lon_deg},{HOME.alt_m:g},0",
                ],
                cwd=d,
                stdout=out,
                stderr=subprocess.STDOUT,
            )
            try:
                asyncio.run(run("tcp:127.0.0.1:5760", a.speedup))
            finally:
                proc.terminate()
                proc.wait(10)
    elif a.emulator:
        from cropduster_sim.emulator import EmulatorConfig, EmulatorThread

        th = EmulatorThread(EmulatorConfig(vehicles=1, base_port=0, speedup=a.speedup, home=HOME, boot_s=5.0))
        th.start()
        try:
            asyncio.run(run(f"tcp:127.0.0.1:{th.addresses[0][1]}", a.speedup))
        finally:
            th.stop()
    else:
        ap.error("give --sitl BINARY or --emulator")


if __name__ == "__main__":
    main()
