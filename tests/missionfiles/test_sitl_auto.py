"""A pre-planned sortie flown by real ArduCopter 4.7 SITL (opt-in): the demo field's drone-1.plan
uploaded and started with the commands docs/reference.md gives, watched by an independent pymavlink
observer on SITL's second port (5762).

Enabled when ARDUCOPTER_SITL names the SITL binary (its copter.parm beside it; the spray drone's
sim/params/spray-drone.parm is added); run it inside a private network namespace::

    unshare -n bash -c 'ip link set lo up; ARDUCOPTER_SITL=/path/to/arducopter \\
        ARDUCOPTER_SITL_SPEEDUP=5 python -m pytest tests/missionfiles/test_sitl_auto.py -q -s'

Checks: `upload` verifies (exit 0), `start-mission` leaves FENCE_ENABLE = 1, every waypoint is
flown over, the pump is on only on the plan's spray legs and off at the end, and the release
and the time to disarmed are plan-summary's within 5 %, the release never above the tank. Twice:
the plan dosed by time, and dosed per metre (`[plan] dose = "metre"`) with the pump guard loaded
at boot, configured by `prepare` and heard from a 2 Hz ground station on the third port.
Measured figures: docs/autopilot-notes.md#a-planned-sortie-on-sitl."""

from __future__ import annotations

import json
import math
import os
import threading
import time
from pathlib import Path

import numpy as np
import pytest
import shapely
from shapely.geometry import LineString

from cropduster.cli.main import main
from cropduster.config import load_mission
from cropduster.link.codec import connect
from cropduster.link.codec import mavlink as M
from cropduster.missionfiles import read_mission_file
from cropduster.onboard import SCRIPT_NAME, SCRIPT_PATH
from cropduster_sim.params import SPRAY_DRONE_PARM
from tests.sitl_helpers import PORT, start_sitl, stop_sitl

SITL = os.environ.get("ARDUCOPTER_SITL")
SPEEDUP = float(os.environ.get("ARDUCOPTER_SITL_SPEEDUP", "1"))
DEMO = Path(__file__).resolve().parents[2] / "missions" / "demo-field.toml"
pytestmark = pytest.mark.skipif(not SITL, reason="opt-in: set ARDUCOPTER_SITL to the SITL binary")


class Observer(threading.Thread):
    """An independent client on SITL's second port: positions, servo 9, reached items, modes,
    FENCE_ENABLE, by SITL's own clock (time_boot_ms)."""

    def __init__(self, port: int) -> None:
        super().__init__(daemon=True)
        self.conn = connect(
            f"tcp:127.0.0.1:{port}", source_system=254, source_component=191, autoreconnect=False
        )
        hb = self.conn.recv_match(type="HEARTBEAT", blocking=True, timeout=30)
        assert hb is not None, "no HEARTBEAT from SITL's second port"
        self.sysid = hb.get_srcSystem()
        for mid, hz in ((32, 10), (36, 10), (42, 2)):
            self.conn.mav.command_long_send(
                self.sysid, 0, M.MAV_CMD_SET_MESSAGE_INTERVAL, 0, mid, 1e6 / hz, 0, 0, 0, 0, 0
            )
        self.pos: list[tuple[float, float, float]] = []  # t, north, east (EKF origin = home)
        self.pwm: list[tuple[float, int]] = []
        self.current: list[tuple[float, int]] = []
        self.reached: dict[int, float] = {}
        self.armed: list[tuple[float, bool]] = []
        self.fence_enable: list[float] = []
        self.texts: list[str] = []
        self.done = threading.Event()

    def run(self) -> None:
        t = 0.0
        was_armed = False
        while not self.done.is_set():
            m = self.conn.recv_match(blocking=True, timeout=0.5)
            if m is None:
                continue
            kind = m.get_type()
            if hasattr(m, "time_boot_ms"):
                t = m.time_boot_ms / 1e3
            if kind == "LOCAL_POSITION_NED":
                self.pos.append((t, m.x, m.y))
            elif kind == "SERVO_OUTPUT_RAW":
                self.pwm.append((m.time_usec / 1e6, m.servo9_raw))
            elif kind == "MISSION_CURRENT":
                self.current.append((t, m.seq))
            elif kind == "MISSION_ITEM_REACHED":
                self.reached.setdefault(m.seq, t)
            elif kind == "STATUSTEXT":
                self.texts.append(m.text)
            elif kind == "PARAM_VALUE" and m.param_id == "FENCE_ENABLE":
                self.fence_enable.append(m.param_value)
            elif kind == "HEARTBEAT" and m.get_srcSystem() == self.sysid and m.type != 6:
                armed = bool(m.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED)
                if armed != was_armed:
                    self.armed.append((t, armed))
                    was_armed = armed

    def ask_fence(self) -> None:
        self.conn.mav.param_request_read_send(self.sysid, 0, b"FENCE_ENABLE", -1)


def _legs(m, origin, home_xy):
    """Waypoints (local metres) and the spray-on legs of a mission, from its items."""
    here, on, wps, spray = home_xy, False, [], []
    for it in m.items:
        if it.command == M.MAV_CMD_DO_SET_SERVO:
            on = it.params[1] > 1000
        elif it.command == M.MAV_CMD_NAV_WAYPOINT:
            nxt = origin.to_enu(it.lat_deg, it.lon_deg, origin.alt_m)[:2]
            wps.append(nxt)
            if on and nxt != here:
                spray.append(LineString([here, nxt]))
            here = nxt
    return wps, spray


class Heartbeats(threading.Thread):
    """A ground station's 2 Hz HEARTBEAT as system 255 (MAV_GCS_SYSID) on SITL's third port:
    the pump guard holds the pump off without one."""

    def __init__(self, port: int) -> None:
        super().__init__(daemon=True)
        self.conn = connect(
            f"tcp:127.0.0.1:{port}", source_system=255, source_component=190, autoreconnect=False
        )
        self.done = threading.Event()

    def run(self) -> None:
        while not self.done.wait(0.5 / SPEEDUP):
            self.conn.mav.heartbeat_send(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, 0)
            while self.conn.recv_match(blocking=False) is not None:
                pass


def test_a_planned_sortie_flies_on_sitl_as_planned(demo_plan: Path, tmp_path: Path, capsys) -> None:
    _fly(demo_plan, tmp_path, capsys, guard=False)


def test_a_sortie_dosed_per_metre_flies_on_sitl_as_planned(metre_plan: Path, tmp_path: Path, capsys) -> None:
    """The pump guard on board (loaded at boot, configured by `prepare`), a GCS heartbeat, and
    the plan's per-metre PWMs scaled by ground speed (CDG_DOSE_SPD set by `upload`)."""
    _fly(metre_plan, tmp_path, capsys, guard=True)


def _fly(plan_dir: Path, tmp_path: Path, capsys, guard: bool) -> None:
    """Fly drone 1's sortie of ``plan_dir`` on SITL and check it against its plan-summary."""
    mission = load_mission(DEMO)
    origin = mission.field.origin
    summary = json.loads((plan_dir / "plan-summary.json").read_text())["drones"][0]
    plan = plan_dir / "drone-1.plan"
    m = read_mission_file(plan)
    home = f"{m.home[0]},{m.home[1]},{m.home[2]:g},0"
    defaults = [SPRAY_DRONE_PARM]
    if guard:  # the guard in the scripts folder, loaded at boot
        (tmp_path / "scripts").mkdir()
        (tmp_path / "scripts" / SCRIPT_NAME).write_bytes(SCRIPT_PATH.read_bytes())
        (tmp_path / "guard.parm").write_text("SCR_ENABLE 1\n")
        defaults.append(tmp_path / "guard.parm")
    proc = start_sitl(SITL, tmp_path, speedup=SPEEDUP, home=home, defaults=defaults)
    conn = f"tcp:127.0.0.1:{PORT}"
    beats = None
    try:
        if guard:
            prep = ["prepare", str(DEMO), "--vehicle", conn, "--speedup", f"{SPEEDUP:g}"]
            assert main(prep) == 0, capsys.readouterr()
            beats = Heartbeats(PORT + 3)
            beats.start()
        assert main(["upload", str(plan), "--vehicle", conn]) == 0  # boots SITL, verifies
        assert "verified" in capsys.readouterr().out
        obs = Observer(PORT + 2)
        obs.start()
        assert main(["start-mission", "--vehicle", conn, "--ready-timeout", "150"]) == 0
        obs.ask_fence()
        deadline = time.monotonic() + 2 * (summary["flight_time_s"] + 120) / SPEEDUP
        while not (len(obs.armed) >= 2 and not obs.armed[-1][1]):
            assert time.monotonic() < deadline, "the sortie did not end"
            time.sleep(1.0)
        obs.ask_fence()
        time.sleep(2.0)
        obs.done.set()
        obs.join(5)
    finally:
        if beats is not None:
            beats.done.set()
        stop_sitl(proc)
    assert obs.fence_enable and all(v == 1 for v in obs.fence_enable), obs.fence_enable
    assert not [t for t in obs.texts if t.startswith("Lua") or "CDG error" in t], obs.texts
    if guard:  # the guard ran and held nothing off while the sortie sprayed
        print("guard texts:", [t for t in obs.texts if t.startswith("CDG")])
    armed_t, disarmed_t = obs.armed[0][0], obs.armed[-1][0]
    start_t = next(t for t, s in obs.current if t >= armed_t and s >= 1)  # MISSION_START
    flown_s = disarmed_t - start_t
    pwm = np.array([p for p in obs.pwm if armed_t - 1 <= p[0] <= disarmed_t + 1], dtype=float)
    frac = np.clip(
        (pwm[:-1, 1] - mission.plan.pwm_off) / (mission.plan.pwm_full - mission.plan.pwm_off), 0, 1
    )
    rate = float(mission.vehicles.spray_max_rate) / float(mission.field.time_scale_s)
    released = float(np.sum(frac * np.diff(pwm[:, 0])) * rate)
    tank = mission.plan.tank if mission.plan.tank is not None else mission.vehicles.payload
    print(
        f"SITL x{SPEEDUP:g}: released {released:.4g} (plan {summary['pesticide']:.4g}), "
        f"MISSION_START to disarmed {flown_s:.1f} s (plan {summary['flight_time_s']:.1f} s)"
    )
    assert released == pytest.approx(summary["pesticide"], rel=0.05)
    assert released <= tank
    assert flown_s == pytest.approx(summary["flight_time_s"], rel=0.05)
    # the track: every waypoint flown over (within WPNAV_RADIUS), the pump on only on the
    # plan's spray legs (3 m: the footprint of one 0.1 s sample and the corners), off at the end
    hx, hy = origin.to_enu(m.home[0], m.home[1], origin.alt_m)[:2]
    track = np.array([(hx + e, hy + n) for _t, n, e in obs.pos])
    wps, spray = _legs(m, origin, (hx, hy))
    pts = shapely.points(track)
    line = shapely.linestrings(track)
    assert max(float(shapely.distance(line, shapely.points(w))) for w in wps) < 2.0
    tpos = np.array([t for t, _, _ in obs.pos])
    on_t = pwm[pwm[:, 1] > mission.plan.pwm_off, 0]
    idx = np.clip(np.searchsorted(tpos, on_t), 0, len(tpos) - 1)
    on_pts = pts[idx]
    assert len(on_pts) > 100
    assert float(np.max(shapely.distance(shapely.union_all(spray), on_pts))) < 3.0
    assert shapely.covers(mission.field.polygon, on_pts).all()
    assert pwm[-1, 1] == mission.plan.pwm_off
    assert math.isfinite(flown_s)
