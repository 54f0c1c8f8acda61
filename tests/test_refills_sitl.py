"""One refill cycle of `cropduster fly` on real ArduCopter SITL (opt-in): one drone, a small
tank, the tender 37 m from home inside the field, the crew's confirmation on stdin
(`fly --refill-confirm`: on SITL nobody refills a tank, docs/reference.md#refills-confirmed-by-the-crew).

The truth is SITL's own output read by an independent client (system 250) on its second port:
SERVO_OUTPUT_RAW (the pump's PWM, integrated into the tank at the linear servo calibration the
link uses), GLOBAL_POSITION_INT and HEARTBEAT (armed). From the moment that tank fell below
`vehicles.refill_below` the pump stays off until the drone is airborne again after the refill;
it touched down at the tender, not at home; it took off again and sprayed. The planner counts
the tank itself (cropduster.service.tick), so its cut may trail the output's crossing: by at
most TANK_SLACK of the tank.

Measured 24 Dec 2026 (ArduCopter 4.7.0-dev SITL at speedup 3, 85 s of wall time, four runs):
the cut 0.05-1.2 s after the output's crossing, at 14.0-14.9 % of the tank; touchdown 0.20-0.24 m
from the tender (37.4 m from home); 15.3-15.5 s on the ground; the pump off 40.5-41.4 s from
the cut to 1 m up again, and on again 1.5-1.7 s later. The emulator on the same mission: cut
0.54 s after the crossing at 14.5 %, touchdown 0.28 m from the tender, 15.7 s on the ground,
pump off 41.9 s, on again 2.1 s after 1 m; it joins 36 mission s sooner (no EKF wait).

Enabled when ARDUCOPTER_SITL names the SITL binary; inside a private network namespace::

    unshare -n bash -c 'ip link set lo up; ARDUCOPTER_SITL=/work/shared/sitl/arducopter \\
        python -m pytest tests/test_refills_sitl.py -q -s -n 0'
"""

from __future__ import annotations

import os
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pytest

from cropduster.geo import GeoOrigin
from cropduster.link.codec import connect
from cropduster.link.codec import mavlink as M
from cropduster_sim.params import SPRAY_DRONE_PARM
from tests.service_helpers import ORIGIN, decisions
from tests.service_helpers import write_mission as write_service_mission
from tests.sitl_helpers import PORT, mesh_readings, start_sitl, stop_sitl

SITL = os.environ.get("ARDUCOPTER_SITL")
pytestmark = pytest.mark.skipif(not SITL, reason="opt-in: set ARDUCOPTER_SITL to the SITL binary")
SPEEDUP = float(os.environ.get("ARDUCOPTER_SITL_SPEEDUP", "3"))
HOME_M = (15.0, 8.0)  # the drone's start point (field frame, m)
STATION = (45.0, 30.0)  # the tender: 37.2 m from home, inside the field, clear of the no-spray zone
BELOW = 0.15
TANK_SLACK = 0.02  # of the tank below refill_below at the cut: measured 0.1-1.0 %
PAYLOAD = 2.0
K = 2.0  # the law k: the pump at spray_max_rate until half the tank, then tapering (~25 s)
MAX_RATE, TIME_SCALE_S = 4.0, 100.0  # the service mission's spray_max_rate and field.time_scale_s
PWM_OFF, PWM_FULL = 1000, 2000  # spray-drone.parm's SERVO9_MIN/MAX: the link's linear pump scale
T_END = 240.0
OBSERVER_SYSID = 250


@dataclass
class Seen:
    """What the observer read, each on SITL's boot clock (s)."""

    pwm: list[tuple[float, int]] = field(default_factory=list)
    pos: list[tuple[float, float, float, float]] = field(default_factory=list)  # t, east, north, alt
    armed: list[tuple[float, bool]] = field(default_factory=list)


class SitlObserver:
    """SITL's second port, read on a thread: the pump output (servo 9), position and armed state."""

    def __init__(self, port: int, origin: GeoOrigin, timeout_s: float = 120.0) -> None:
        end = time.monotonic() + timeout_s
        while True:  # SITL opens its ports once the planner's connection has booted it
            try:
                self.conn = connect(
                    f"tcp:127.0.0.1:{port}",
                    source_system=OBSERVER_SYSID,
                    source_component=191,
                    autoreconnect=False,
                )
                break
            except OSError:
                if time.monotonic() > end:
                    raise
                time.sleep(0.5)
        self.origin, self.seen, self.lock = origin, Seen(), threading.Lock()
        self._now = 0.0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="sitl-observer", daemon=True)
        self._thread.start()
        for mid, hz in (
            (M.MAVLINK_MSG_ID_SERVO_OUTPUT_RAW, 20.0),
            (M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, 10.0),
        ):
            self.conn.mav.command_long_send(
                1, 1, M.MAV_CMD_SET_MESSAGE_INTERVAL, 0, mid, 1e6 / hz, 0, 0, 0, 0, 0
            )

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                m = self.conn.recv_match(blocking=True, timeout=0.1)
            except OSError:
                return
            if m is None or m.get_srcSystem() != 1:
                continue
            kind = m.get_type()
            with self.lock:
                if kind == "SERVO_OUTPUT_RAW" and m.port == 0:
                    self._now = m.time_usec / 1e6
                    self.seen.pwm.append((self._now, int(m.servo9_raw)))
                elif kind == "GLOBAL_POSITION_INT":
                    self._now = m.time_boot_ms / 1e3
                    e, n, _ = self.origin.to_enu(m.lat / 1e7, m.lon / 1e7, self.origin.alt_m)
                    self.seen.pos.append((self._now, e, n, m.relative_alt / 1e3))
                elif kind == "HEARTBEAT" and m.get_srcComponent() == 1:
                    armed = bool(m.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED)
                    self.seen.armed.append((self._now, armed))

    def close(self) -> None:
        """Stop the reader, close the connection."""
        self._stop.set()
        self._thread.join(5)
        self.conn.close()


def write_mission(tmp: Path) -> Path:
    """The service tests' mission with one drone at HOME_M, a small tank, the tender at STATION."""
    p = write_service_mission(tmp, t_end=T_END, payload=PAYLOAD, refill_s=10.0, law="original", k=K)
    text = p.read_text().replace("fence_margin_m = 3.0\n", f"fence_margin_m = 3.0\nrefill_below = {BELOW}\n")
    text = text.replace("count = 4\n", "count = 1\n").replace(
        "initial_m = [[15.0, 8.0], [35.0, 8.0], [55.0, 8.0], [75.0, 8.0]]",
        f"initial_m = [[{HOME_M[0]}, {HOME_M[1]}]]",
    )
    p.write_text(text + f"[refill]\nstation_m = [{STATION[0]}, {STATION[1]}]\nstations = 1\n")
    return p


def crew(proc: subprocess.Popen, out: list[str]) -> None:
    """The crew at the tender: Enter for each drone fly says is waiting; every line kept."""
    assert proc.stdout is not None and proc.stdin is not None
    for line in proc.stdout:
        out.append(line)
        if "is at the refill station" in line:
            proc.stdin.write("\n")
            proc.stdin.flush()


def tank(pwm: list[tuple[float, int]]) -> np.ndarray:
    """The tank level after each pump report: PAYLOAD less the pump fraction x spray_max_rate
    over each interval (model units per field.time_scale_s), as the planner charges it."""
    t = np.array([p[0] for p in pwm])
    frac = np.clip((np.array([p[1] for p in pwm]) - PWM_OFF) / (PWM_FULL - PWM_OFF), 0.0, 1.0)
    spent = np.concatenate([[0.0], np.cumsum(frac[:-1] * np.diff(t))]) * MAX_RATE / TIME_SCALE_S
    return PAYLOAD - spent


def test_one_refill_cycle_at_a_tender_off_home_on_sitl(tmp_path: Path) -> None:
    assert SITL is not None
    origin = GeoOrigin(*ORIGIN)
    lat, lon, _ = origin.to_geodetic(*HOME_M)
    proc = start_sitl(
        SITL,
        tmp_path,
        speedup=SPEEDUP,
        home=f"{lat:.8f},{lon:.8f},{ORIGIN[2]:g},0",
        defaults=[Path(SPRAY_DRONE_PARM)],
    )
    mp, out = write_mission(tmp_path), tmp_path / "run"
    csv = mesh_readings(tmp_path / "readings-in.csv", T_END)
    cmd = [sys.executable, "-m", "cropduster", "fly", str(mp), "--vehicle", f"tcp:127.0.0.1:{PORT}"]
    cmd += ["--sensors", f"file:{csv}", "--out", str(out), "--speedup", f"{SPEEDUP:g}"]
    cmd += ["--connect-timeout", "120", "--refill-confirm", "--no-guard"]
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    lines: list[str] = []
    planner = obs = None
    try:
        planner = subprocess.Popen(
            cmd, stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env
        )
        reader = threading.Thread(target=crew, args=(planner, lines), daemon=True)
        reader.start()
        obs = SitlObserver(PORT + 2, origin)
        planner.wait(timeout=120 + 3 * T_END / SPEEDUP + 300)
        reader.join(10)
        err = planner.stderr.read() if planner.stderr else ""
    finally:
        if planner is not None and planner.poll() is None:
            planner.kill()
        if obs is not None:
            obs.close()
        stop_sitl(proc)
    print("".join(lines[-15:]))
    assert planner.returncode == 0, err[-2000:]
    # one refill, one question to the crew, one confirmation
    assert sum("is at the refill station" in x for x in lines) == 1, lines[-20:]
    assert sum("refill confirmed by the crew" in x for x in lines) == 1, lines[-20:]
    s = obs.seen
    pwm, pos, armed = s.pwm, np.array(s.pos), s.armed
    assert pwm and pwm[0][1] <= PWM_OFF, pwm[
        :3
    ]  # the record begins before the first spray (0: no output yet)
    level = tank(pwm)
    below = np.flatnonzero(level < BELOW * PAYLOAD)
    assert below.size, f"the tank never fell below {BELOW}: {level[-1]:.3f} left"
    t_below = pwm[below[0]][0]
    # touchdown at the tender: the first disarm after the threshold, where it stood then
    t_down = next(t for t, a in armed if t > t_below and not a)
    at = pos[np.argmin(np.abs(pos[:, 0] - t_down))]
    d_station = float(np.hypot(at[1] - STATION[0], at[2] - STATION[1]))
    d_home = float(np.hypot(at[1] - HOME_M[0], at[2] - HOME_M[1]))
    # airborne again: the first position above 1 m (min_spray_alt_m) after the touchdown
    t_up = next(t for t, _, _, alt in pos if t > t_down and alt > 1.0)
    # the pump's cut for the refill: the first report off after the crossing. The planner counts
    # the tank itself (cropduster.service.tick: the acknowledged rate on its mission clock, per
    # 0.5 s tick), so its crossing may trail the output's by TANK_SLACK of the tank at most
    k_cut = next(k for k in range(below[0], len(pwm)) if pwm[k][1] <= PWM_OFF)
    t_cut, left_cut = pwm[k_cut][0], float(level[k_cut]) / PAYLOAD
    on_between = [(t, p) for t, p in pwm if t_cut < t < t_up and p > PWM_OFF]
    sprayed_after = [(t, p) for t, p in pwm if t > t_up and p > PWM_OFF]
    dec = decisions(out)
    sent = [
        d["t"]
        for d in dec
        for e in d.get("events", [])
        if e["kind"] == "pump_off" and e["reason"] == "refill"
    ]
    print(
        f"SITL x{SPEEDUP:g}: tank below {BELOW} at boot t {t_below:.1f} s, pump cut {t_cut - t_below:+.2f} s "
        f"from it at {left_cut:.1%} of the tank, touchdown {t_down:.1f} s at {d_station:.2f} m from the "
        f"tender ({d_home:.1f} m from home), airborne {t_up:.1f} s: pump off {t_up - t_cut:.1f} s; "
        f"sprayed again {sprayed_after[0][0] - t_up if sprayed_after else float('nan'):.1f} s after; "
        f"planner's refill pump_off at mission t {sent}"
    )
    assert sent, "the planner never sent the drone to refill"
    assert left_cut >= BELOW - TANK_SLACK, (t_below, t_cut, left_cut)
    assert on_between == [], on_between[:5]
    assert d_station <= 3.0 and d_home > 30.0, (d_station, d_home)
    assert t_up - t_down >= 10.0  # on the ground for refill_s at least
    assert sprayed_after, "no spray after the refill"
