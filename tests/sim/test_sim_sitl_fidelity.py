"""Opt-in: the same scripted flight against real ArduCopter 4.7 SITL and against the emulator;
the emulator's figures must be SITL's within 20 %.

Enabled when ARDUCOPTER_SITL names the SITL binary (its copter.parm beside it); run it inside a
private network namespace, as SITL listens on every interface::

    unshare -n bash -c 'ip link set lo up; ARDUCOPTER_SITL=/work/shared/sitl/arducopter \
        ARDUCOPTER_SITL_SPEEDUP=5 python -m pytest tests/sim/test_sim_sitl_fidelity.py -q -s'

Every figure is taken from the vehicle's own time_boot_ms, so the speedup does not enter it.
"""

from __future__ import annotations

import math
import os
import time
from pathlib import Path

import pytest

from cropduster_sim.emulator import EmulatorConfig, EmulatorThread
from cropduster_sim.testing import Gcs, M, ekf_ready
from tests.sitl_helpers import PORT, start_sitl, stop_sitl

SITL = os.environ.get("ARDUCOPTER_SITL")
pytestmark = pytest.mark.skipif(not SITL, reason="opt-in: set ARDUCOPTER_SITL to the SITL binary")
SPEEDUP = float(os.environ.get("ARDUCOPTER_SITL_SPEEDUP", "1"))


def profile(port: int, speedup: float) -> dict[str, float]:
    """Fly the scripted sequence on the vehicle at ``port``; return its figures (sim seconds)."""
    g = Gcs(port, timeout=60.0)
    g.auto_heartbeat = 0.2
    wall = 1.0 / speedup
    try:
        assert g.wait_heartbeat() is not None
        for mid in (
            M.MAVLINK_MSG_ID_LOCAL_POSITION_NED,
            M.MAVLINK_MSG_ID_EKF_STATUS_REPORT,
            M.MAVLINK_MSG_ID_ATTITUDE,
        ):
            assert g.request(mid, 10) == M.MAV_RESULT_ACCEPTED
        assert g.wait("EKF_STATUS_REPORT", ekf_ready, timeout=120 * wall + 10) is not None
        lp = g.recv("LOCAL_POSITION_NED")  # the first local position after the EKF is ready
        out = {"ekf_ready_s": lp.time_boot_ms / 1e3}
        # SET_MODE (message): no COMMAND_ACK, the HEARTBEAT shows the mode
        g.mav.set_mode_send(g.conn.target_system, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 4)
        hb = g.wait("HEARTBEAT", lambda m: m.custom_mode == 4, timeout=5 * wall + 2)
        assert hb is not None
        out["set_mode_acks"] = float(
            g.recv("COMMAND_ACK", timeout=2 * wall + 0.5, cond=lambda m: m.command == 11) is not None
        )
        for _ in range(30):  # arming may be refused for a while: retry, as a client must
            if g.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_ACCEPTED:
                break
            time.sleep(wall)
        assert g.command(M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 4.0) == M.MAV_RESULT_ACCEPTED
        t0 = g.recv("LOCAL_POSITION_NED").time_boot_ms / 1e3
        up = g.wait("LOCAL_POSITION_NED", lambda m: m.z < -3.2, timeout=30 * wall + 5)
        out["takeoff_3_2_m_s"] = up.time_boot_ms / 1e3 - t0
        g.wait("LOCAL_POSITION_NED", lambda m: m.time_boot_ms / 1e3 > t0 + 12.0, timeout=30 * wall + 5)
        g.mav.set_position_target_local_ned_send(
            0, g.conn.target_system, 0, 1, 3576, -35.36, -35.36, -4.0, 0, 0, 0, 0, 0, 0, 0, 0
        )
        t0 = g.recv("LOCAL_POSITION_NED").time_boot_ms / 1e3
        peak, arrived, overshoot = 0.0, None, 0.0
        while True:
            m = g.recv("LOCAL_POSITION_NED", timeout=10 * wall + 5)
            t = m.time_boot_ms / 1e3 - t0
            if t > 16.0:
                break
            peak = max(peak, math.hypot(m.vx, m.vy))
            dist = math.hypot(m.x + 35.36, m.y + 35.36)
            if arrived is None and dist < 0.5:
                arrived = t
            if m.x < -35.36:
                overshoot = max(overshoot, dist)
        out.update(
            goto_50_m_s=arrived,
            goto_peak_m_s=peak,
            goto_overshoot_m=overshoot,
            heading_deg=math.degrees(g.recv("ATTITUDE").yaw) % 360,
        )
        return out
    finally:
        g.close()


@pytest.fixture
def sitl(tmp_path: Path):
    proc = start_sitl(SITL, tmp_path, speedup=SPEEDUP)
    try:
        yield PORT
    finally:
        stop_sitl(proc)


def test_the_emulator_flies_the_script_as_sitl_does(sitl):
    real = profile(sitl, SPEEDUP)
    with EmulatorThread(EmulatorConfig(base_port=0, speedup=10.0)) as th:  # default boot: 41 s
        emu = profile(th.addresses[0][1], 10.0)
    print("SITL", real, "\nemulator", emu)
    assert real["set_mode_acks"] == emu["set_mode_acks"] == 0.0
    for key in ("ekf_ready_s", "takeoff_3_2_m_s", "goto_50_m_s", "goto_peak_m_s", "goto_overshoot_m"):
        assert abs(emu[key] - real[key]) <= 0.2 * abs(real[key]), (key, real[key], emu[key])
    assert abs((emu["heading_deg"] - real["heading_deg"] + 180) % 360 - 180) < 5.0
