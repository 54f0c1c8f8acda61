"""Opt-in: a link cut both ways (the GCS goes silent) on real ArduCopter 4.7 SITL and on the
emulator, with FS_GCS_ENABLE 5 (LAND): when the failsafe comes, how long AC_Sprayer's pump runs
on (flying at 10 m/s, SPRAY_SPEED_MIN 100; and hovering with SPRAY_SPEED_MIN 0), when the copter
disarms, and what a DO_SET_SERVO pump does. The emulator's figures must be SITL's within 20 %.

Enabled when ARDUCOPTER_SITL names the SITL binary (copter.parm beside it); inside a private
network namespace (SITL listens on every interface)::

    unshare -n bash -c 'ip link set lo up; ARDUCOPTER_SITL=/work/shared/sitl/arducopter \
        python -m pytest tests/sim/test_sim_sitl_linkloss.py -q -s'

Times come from the vehicle's time_boot_ms (SYSTEM_TIME, GLOBAL_POSITION_INT), so the speedup
does not enter them.
"""

from __future__ import annotations

import math
import os
import time
from pathlib import Path

import pytest

from cropduster_sim.emulator import EmulatorConfig, EmulatorThread
from cropduster_sim.params import SPRAY_DRONE_PARM, read_parm
from cropduster_sim.testing import Gcs, M, ekf_ready
from tests.sitl_helpers import PORT, start_sitl, stop_sitl

SITL = os.environ.get("ARDUCOPTER_SITL")
pytestmark = pytest.mark.skipif(not SITL, reason="opt-in: set ARDUCOPTER_SITL to the SITL binary")
SPEEDUP = 5.0
FS_TIMEOUT_S = 3.0


def _param(g: Gcs, name: str, value: float) -> None:
    g.mav.param_set_send(g.conn.target_system, 0, name.encode(), value, M.MAV_PARAM_TYPE_REAL32)
    m = g.recv("PARAM_VALUE", 5, cond=lambda m: m.param_id == name)
    assert m is not None and m.param_value == pytest.approx(value), name


def cut_profile(port: int, pump: str) -> dict[str, float]:
    """Take off, spray (``pump``: "sprayer" flying north at 10 m/s, "hover" AC_Sprayer with
    SPRAY_SPEED_MIN 0, "servo" DO_SET_SERVO 9 1500 flying), go silent; seconds after the
    failsafe until the pump is off / the copter disarmed, and the pump PWM after disarm."""
    g = Gcs(port, timeout=60.0)
    g.auto_heartbeat = 1.0 / SPEEDUP  # one a vehicle second
    wall = 1.0 / SPEEDUP
    try:
        assert g.wait_heartbeat() is not None
        for mid, hz in (
            (M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, 10),
            (M.MAVLINK_MSG_ID_EKF_STATUS_REPORT, 2),
            (M.MAVLINK_MSG_ID_SERVO_OUTPUT_RAW, 10),
            (M.MAVLINK_MSG_ID_SYSTEM_TIME, 10),
        ):
            assert g.request(mid, hz) == M.MAV_RESULT_ACCEPTED
        _param(g, "FS_GCS_ENABLE", 5)
        _param(g, "FS_GCS_TIMEOUT", FS_TIMEOUT_S)
        if pump == "hover":
            for name, value in (("SPRAY_SPEED_MIN", 0), ("SPRAY_PUMP_RATE", 0), ("SPRAY_PUMP_MIN", 50)):
                _param(g, name, value)
        assert g.wait("EKF_STATUS_REPORT", ekf_ready, timeout=120 * wall + 10) is not None
        g.set_mode(4)
        for _ in range(30):
            if g.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_ACCEPTED:
                break
            time.sleep(wall)
        assert g.command(M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 4.0) == M.MAV_RESULT_ACCEPTED
        assert g.wait("GLOBAL_POSITION_INT", lambda m: m.relative_alt > 3500, timeout=30 * wall + 5)
        if pump == "servo":
            assert g.command(M.MAV_CMD_DO_SET_SERVO, 9, 1500) == M.MAV_RESULT_ACCEPTED
        else:
            assert g.command(M.MAV_CMD_DO_SPRAYER, 1) == M.MAV_RESULT_ACCEPTED
        if pump != "hover":
            g.mav.set_position_target_local_ned_send(
                0, g.conn.target_system, 0, 1, 3576, 150.0, 0.0, -4.0, 0, 0, 0, 0, 0, 0, 0, 0
            )
            assert g.wait(
                "GLOBAL_POSITION_INT", lambda m: math.hypot(m.vx, m.vy) > 900, timeout=30 * wall + 5
            )
        t0 = g.recv("SYSTEM_TIME").time_boot_ms
        g.wait("SYSTEM_TIME", lambda m: m.time_boot_ms > t0 + 2000, timeout=10)
        on = g.recv("SERVO_OUTPUT_RAW").servo9_raw
        g.auto_heartbeat = None  # the cut: the vehicle hears nothing more
        out: dict[str, float] = {"pump_before": on}
        t = 0.0
        end = time.monotonic() + 120 * wall + 20
        while time.monotonic() < end:
            m = g.recv(["SYSTEM_TIME", "SERVO_OUTPUT_RAW", "HEARTBEAT", "STATUSTEXT"], 5)
            assert m is not None
            kind = m.get_type()
            if kind == "SYSTEM_TIME":
                t = m.time_boot_ms / 1e3
            elif kind == "STATUSTEXT" and "GCS Failsafe" in m.text:
                out.setdefault("fs_t", t)
            elif kind == "SERVO_OUTPUT_RAW" and "fs_t" in out:
                if m.servo9_raw <= 1000:
                    out.setdefault("pump_off_s", t - out["fs_t"])
                if "disarmed_s" in out and t > out["fs_t"] + out["disarmed_s"] + 2:
                    out["pump_after_disarm"] = m.servo9_raw
                    break
            elif kind == "HEARTBEAT" and m.type != M.MAV_TYPE_GCS and "fs_t" in out:
                if m.custom_mode == 9:
                    out.setdefault("land_s", t - out["fs_t"])
                if not m.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED:
                    out.setdefault("disarmed_s", t - out["fs_t"])
        return out
    finally:
        g.close()


@pytest.fixture
def sitl(tmp_path: Path):
    parm = tmp_path / "spray-drone.parm"  # the missions' configuration, without comments
    parm.write_text("".join(f"{k} {v:g}\n" for k, v in read_parm(SPRAY_DRONE_PARM)))
    procs = []
    try:
        yield lambda: procs.append(start_sitl(SITL, tmp_path, speedup=SPEEDUP, defaults=(parm,))) or PORT
    finally:
        for proc in procs:
            stop_sitl(proc)


@pytest.mark.parametrize("pump", ["sprayer", "hover", "servo"])
def test_a_silent_gcs_lands_the_copter_and_only_a_moving_sprayer_stops(sitl, pump):
    proc_port = sitl()
    real = cut_profile(proc_port, pump)
    with EmulatorThread(
        EmulatorConfig(base_port=0, speedup=10.0, params=tuple(read_parm(SPRAY_DRONE_PARM)))
    ) as th:
        emu = cut_profile(th.addresses[0][1], pump)
    print(pump, "SITL", real, "\nemulator", emu)
    for fig in (real, emu):
        assert fig["land_s"] < 1.1  # FS_GCS_ENABLE 5: LAND (SITL shows it in its next 1 Hz HEARTBEAT)
    assert abs(emu["disarmed_s"] - real["disarmed_s"]) <= 0.2 * real["disarmed_s"]
    if pump == "sprayer":  # braking below SPRAY_SPEED_MIN stops AC_Sprayer (SITL: 5.4 s)
        assert abs(emu["pump_off_s"] - real["pump_off_s"]) <= 0.2 * real["pump_off_s"]
        assert emu["pump_off_s"] < emu["disarmed_s"]
    else:  # no interlock: the pump runs on through LAND, touchdown and disarm
        assert "pump_off_s" not in real and "pump_off_s" not in emu
        assert real["pump_after_disarm"] == emu["pump_after_disarm"] == 1500
