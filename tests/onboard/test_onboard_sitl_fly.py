"""`cropduster fly` with the pump guard on real ArduCopter 4.7 SITL (opt-in): fly uploads and
loads the guard itself (reboot, reconnect), flies a 10-minute mission spraying on readings
played from a file, and then: the planner SIGKILLed mid-spray, and in a second session the
link cut both ways mid-spray; each time the pump goes off within CDG_TIMEOUT + 0.3 s, measured
from SITL's own SERVO_OUTPUT_RAW on its second port by an independent client (system 250).

Enabled when ARDUCOPTER_SITL names the SITL binary; inside a private network namespace::

    unshare -n bash -c 'ip link set lo up; ARDUCOPTER_SITL=/work/shared/sitl/arducopter \
        python -m pytest tests/onboard/test_onboard_sitl_fly.py -q -s'

SITL at speedup 3, where the guard's CDG_TIMEOUT is its default 1.5 s. Measured 24 Dec 2026
(ArduCopter 4.7.0-dev SITL, 257 s of wall time for both): fly uploaded, rebooted (reconnecting
to SITL's restarted process) and configured the guard; 10 minutes of spraying flight without an
"exceeded time limit" or "Lua:" text; pump off 1.16 s after the SIGKILL and 1.20 s after the
two-way cut (the guard counts from the last heartbeat, which at 2 Hz came up to 0.5 s before)."""

from __future__ import annotations

import os
import signal
import time
from pathlib import Path

import pytest

from cropduster_sim.params import SPRAY_DRONE_PARM
from tests.guard_helpers import CutRelay, Observer
from tests.service_helpers import start_planner, wait_line, write_mission
from tests.sitl_helpers import PORT, mesh_readings, start_sitl, stop_sitl

SITL = os.environ.get("ARDUCOPTER_SITL")
pytestmark = pytest.mark.skipif(not SITL, reason="set ARDUCOPTER_SITL to run against real SITL")
SPEEDUP = 3.0
PWM_OFF = 1000
BOUND_S = 1.5 + 0.3
ONE_DRONE = ["--set", "vehicles.count=1", "--set", "vehicles.initial_m=[[15.0, 8.0]]"]


def sitl(tmp: Path):
    """SITL with the spray drone's parameters and scripting on, from a wiped EEPROM."""
    (tmp / "scripts").mkdir(exist_ok=True)
    parm = tmp / "guard.parm"
    parm.write_text("SCR_ENABLE 1\n")
    return start_sitl(SITL, tmp, speedup=SPEEDUP, defaults=[SPRAY_DRONE_PARM, parm])


def vehicle_now(obs: Observer) -> float:
    """SITL's boot clock now, from the observer's last SERVO_OUTPUT_RAW and the wall since."""
    with obs.lock:
        t, _ = obs.pwm[-1]
    return t  # at 50 Hz the last report is at most ~20 ms of vehicle time old


def fly(tmp: Path, t_end: float, vehicle: str) -> object:
    """`cropduster fly` of the one-drone mission against ``vehicle``, readings from a file."""
    import sys

    mp = write_mission(tmp, t_end=t_end)
    csv = mesh_readings(tmp / "readings-in.csv", t_end)
    cmd = [
        sys.executable,
        "-m",
        "cropduster",
        "fly",
        str(mp),
        "--vehicle",
        vehicle,
        "--sensors",
        f"file:{csv}",
    ]
    cmd += ["--out", str(tmp / "run"), "--speedup", str(SPEEDUP), "--connect-timeout", "120", *ONE_DRONE]
    return start_planner(cmd)


def wait_spraying(obs: Observer, timeout_s: float, steady_s: float = 1.0) -> None:
    """Wait (wall) until the pump has run for ``steady_s`` of vehicle time with the guard
    holding nothing (its last CDG_OK 0)."""
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        with obs.lock:
            now = obs.pwm[-1][0] if obs.pwm else 0.0
            recent = [p for t, p in obs.pwm if t >= now - steady_s]
            free = bool(obs.cdg_ok) and obs.cdg_ok[-1][1] == 0
        if free and len(recent) >= 5 and min(recent) > PWM_OFF and now - obs.pwm[0][0] > steady_s:
            return
        time.sleep(0.05)
    raise AssertionError(f"the pump did not run steadily within {timeout_s:g} s")


def test_a_ten_minute_flight_then_a_sigkilled_planner_on_sitl(tmp_path):
    proc = sitl(tmp_path)
    planner = obs = None
    try:
        planner = fly(tmp_path, 700.0, f"tcp:127.0.0.1:{PORT}")
        wait_line(planner, "flying", timeout=300)
        obs = Observer(PORT + 2)
        assert (tmp_path / "scripts" / "pump_guard.lua").exists()
        wait_spraying(obs, 120)
        time.sleep(600 / SPEEDUP)  # ten minutes of flight
        wait_spraying(obs, 120)
        os.kill(planner.pid, signal.SIGKILL)
        t_kill = vehicle_now(obs)
        assert obs.wait_pwm(PWM_OFF, 10)
        off = obs.first_at(PWM_OFF, t_kill) - t_kill
        print(f"SITL: planner SIGKILLed, pump off {off:.2f} s later")
        texts = (tmp_path / "sitl.log").read_text(errors="replace") + "\n".join(obs.texts)
        assert "exceeded time limit" not in texts and not [t for t in obs.texts if t.startswith("Lua:")]
        assert 0.0 < off <= BOUND_S
    finally:
        if planner is not None and planner.poll() is None:
            planner.kill()
        if obs is not None:
            obs.close()
        stop_sitl(proc)


def test_a_link_cut_both_ways_mid_spray_on_sitl(tmp_path):
    proc = sitl(tmp_path)
    relay = CutRelay(PORT)
    planner = obs = None
    try:
        planner = fly(tmp_path, 300.0, f"tcp:127.0.0.1:{relay.port}")
        wait_line(planner, "flying", timeout=300)
        obs = Observer(PORT + 2)
        wait_spraying(obs, 120)
        relay.cut()
        t_cut = vehicle_now(obs)
        assert obs.wait_pwm(PWM_OFF, 10)
        off = obs.first_at(PWM_OFF, t_cut) - t_cut
        print(f"SITL: link cut both ways, pump off {off:.2f} s later")
        assert 0.0 < off <= BOUND_S
    finally:
        if planner is not None and planner.poll() is None:
            planner.kill()
        if obs is not None:
            obs.close()
        relay.close()
        stop_sitl(proc)
