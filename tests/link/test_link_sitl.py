"""The ArduPilot link flies real ArduCopter 4.7 SITL (opt-in) and the emulator with one sequence.

Enabled when ARDUCOPTER_SITL names the SITL binary (its copter.parm beside it); run it inside a
private network namespace, as SITL listens on every interface::

    unshare -n bash -c 'ip link set lo up; ARDUCOPTER_SITL=/work/shared/sitl/arducopter \
        python -m pytest tests/link/test_link_sitl.py -q -s'

The truth is SITL itself, read by an independent pymavlink client on its second port (5762).
ARDUCOPTER_SITL_SPEEDUP (default 1) sets SITL's --speedup.
"""

from __future__ import annotations

import asyncio
import math
import os
import time
from pathlib import Path

import pytest

from cropduster.geo import GeoOrigin, from_degE7
from cropduster.link.vehicle import LinkConfig, Setpoint
from cropduster_sim.emulator import EmulatorConfig, EmulatorThread
from tests.sitl_helpers import connect_retrying, start_sitl, stop_sitl

SITL = os.environ.get("ARDUCOPTER_SITL")
HOME = GeoOrigin(41.98702, -93.63125, 300.0)
SPEEDUP = float(os.environ.get("ARDUCOPTER_SITL_SPEEDUP", "1"))


@pytest.fixture
def sitl(tmp_path: Path):
    proc = start_sitl(SITL, tmp_path, speedup=SPEEDUP, home=f"{HOME.lat_deg},{HOME.lon_deg},{HOME.alt_m:g},0")
    try:
        yield proc
    finally:
        stop_sitl(proc)


def observer_position(port: int) -> tuple[tuple[float, float, float], int | None]:
    """(x, y, alt) in the home-origin frame and servo 9 PWM, read by a plain pymavlink client."""
    from cropduster_sim.testing import Gcs, M

    g = Gcs(port, source_system=254, timeout=10.0)
    try:
        assert g.wait_heartbeat() is not None
        g.request(M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, 5)
        g.request(M.MAVLINK_MSG_ID_SERVO_OUTPUT_RAW, 5)
        p = g.recv("GLOBAL_POSITION_INT")
        s = g.recv("SERVO_OUTPUT_RAW")
        x, y, _ = HOME.to_enu(from_degE7(p.lat), from_degE7(p.lon), HOME.alt_m)
        return (x, y, p.relative_alt / 1000.0), getattr(s, "servo9_raw", None)
    finally:
        g.close()


def fly_sequence(port: int, observer_port: int, speedup: float, tlog: Path) -> dict[str, float]:
    """Connect, EKF wait, GUIDED, arm, take off, goto, a target outside the fence, servo, RTL;
    checked by an independent observer client. Returns the figures (vehicle seconds, metres)."""
    figures: dict[str, float] = {}

    async def fly() -> None:
        cfg = LinkConfig(f"tcp:127.0.0.1:{port}", origin=HOME, speedup=speedup, tlog=tlog)
        t0 = time.monotonic()
        link = await connect_retrying(cfg)

        async def observe():
            return await asyncio.to_thread(observer_position, observer_port)

        try:
            await link.prepare()
            figures["ekf_ready_s"] = (time.monotonic() - t0) * speedup
            t1 = time.monotonic()
            await link.arm_and_takeoff(10.0)
            figures["takeoff_to_8m_s"] = (time.monotonic() - t1) * speedup
            goal = Setpoint(30.0, 20.0, 10.0)
            link.set_target(goal)
            t2 = time.monotonic()
            await link.wait_state(
                lambda: math.dist(link.state.position, goal.position) < 1.0, 60, "arrival at (30, 20, 10)"
            )
            figures["goto_36m_s"] = (time.monotonic() - t2) * speedup
            await link.hold()
            await asyncio.sleep(2.0 / speedup)
            seen, _ = await observe()
            figures["observer_error_m"] = math.dist(seen, goal.position)
            assert math.dist(seen, goal.position) < 1.5, seen
            # a target outside an enabled fence is ignored without a word; the watchdog sees it
            # (FENCE_RADIUS 150 m on copter.parm; the drone is 36 m out)
            await link.set_param("FENCE_ENABLE", 1)
            await asyncio.sleep(1.0 / speedup)
            link.set_target(Setpoint(200.0, 20.0, 10.0))
            t4 = time.monotonic()
            await link.wait_state(lambda: not link.state.progress_ok, 30, "the watchdog")
            figures["watchdog_s"] = (time.monotonic() - t4) * speedup
            seen, _ = await observe()
            assert math.dist(seen, goal.position) < 2.0, seen  # it stayed where it was
            await link.hold(goal)
            await link.set_param("FENCE_ENABLE", 0)
            lo, hi = link._pwm_range
            figures["servo9_min_max"] = lo * 10000 + hi
            await link.set_spray(0.5)
            await asyncio.sleep(1.0 / speedup)
            _, pwm = await observe()
            assert pwm == link.pump_pwm(0.5) == round((lo + hi) / 2), pwm
            await link.finish("rtl")
            _, pwm = await observe()
            assert pwm == lo, pwm  # pump off before RTL, as the vehicle reports it
            t3 = time.monotonic()
            await link.wait_state(lambda: not link.state.armed, 180, "disarm after RTL")
            figures["rtl_to_disarm_s"] = (time.monotonic() - t3) * speedup
            assert math.hypot(link.state.x_m, link.state.y_m) < 2.0
            assert link.state.rejected_signature == 0
        finally:
            await link.close()

    asyncio.run(fly())
    return figures


@pytest.mark.skipif(not SITL, reason="opt-in: set ARDUCOPTER_SITL to the SITL binary")
def test_the_link_flies_arducopter_sitl(sitl, tmp_path):
    figures = fly_sequence(5760, 5762, SPEEDUP, tmp_path / "v.tlog")
    print("SITL figures:", {k: round(v, 2) for k, v in figures.items()})
    assert 20.0 < figures["ekf_ready_s"] < 90.0  # ~41 s on SITL (docs/autopilot-notes.md#ekf-readiness)
    assert figures["servo9_min_max"] == 1100 * 10000 + 1900  # copter.parm's SERVO9_MIN/MAX


def test_the_same_sequence_flies_the_emulator(tmp_path):
    """The SITL sequence, unchanged, against the emulator with its defaults (SITL's boot and
    copter.parm), the observer on the same port (the emulator takes several clients)."""
    th = EmulatorThread(EmulatorConfig(vehicles=1, base_port=0, speedup=20.0, home=HOME))
    th.start()
    try:
        port = th.addresses[0][1]
        figures = fly_sequence(port, port, 20.0, tmp_path / "v.tlog")
    finally:
        th.stop()
    print("emulator figures:", {k: round(v, 2) for k, v in figures.items()})
    assert 35.0 < figures["ekf_ready_s"] < 60.0  # SITL measured 42.1 s with this sequence
