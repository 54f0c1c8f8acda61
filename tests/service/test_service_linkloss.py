"""A drone's link cut both ways mid-spray (a radio out of range): the planner's pump-off cannot
reach it, so the vehicle's own measure must act — the GCS failsafe the planner set at prepare
(vehicles.link_loss_action = "land") and AC_Sprayer (vehicles.pump_method = "sprayer"), which
stops pumping once the copter is slower than SPRAY_SPEED_MIN: in GUIDED often before the
failsafe, as the silent setpoint stream stops the copter GUID_TIMEOUT (3 s) after the cut
(measured 4.5-9.8 s after the cut), at the latest once the failsafe LAND has braked. Judged from
the emulator's own state and logs. ~25-30 s wall (speedup 15, a 140 s lawnmower mission).
"""

from __future__ import annotations

import csv
import math
import time

from tests.service_helpers import (
    CutProxy,
    emulator_events,
    fly_command,
    free_udp_port,
    start_planner,
    start_world,
    wait_line,
    write_mission,
)

SPEEDUP = 15.0
GCS_TIMEOUT_S = 22.5  # 1.5 s of wall time at 15x, the least the link sets (docs/reference.md)
# ArduCopter 4.7 SITL (docs/reference.md, "Link loss"): failsafe LAND from 10 m/s, the pump off 5.4 s after
# the failsafe (braking below SPRAY_SPEED_MIN 4.0 s, AC_Sprayer's 1 s off delay at 3 Hz 1.4 s)
BOUND_S = GCS_TIMEOUT_S + 5.5


def _sprayer_mission(tmp_path):
    mp = write_mission(tmp_path, t_end=140.0, law="lawnmower", gcs_timeout=GCS_TIMEOUT_S)
    text = mp.read_text().replace("params = { k = 0.5 }", "params = { total = 4.0 }")
    mp.write_text(text.replace("pump_servo = 9", 'pump_servo = 9\npump_method = "sprayer"'))
    return mp


def test_a_two_way_cut_lands_the_drone_and_its_own_sprayer_stops(tmp_path):
    mp = _sprayer_mission(tmp_path)
    port = free_udp_port()
    emu_log = tmp_path / "emu"
    th = start_world(mp, emu_log, port, speedup=SPEEDUP)
    k = 3
    proxy = CutProxy(th.addresses[k][1], both_ways=True)
    conns = [f"tcp:127.0.0.1:{p}" for _, p in th.addresses]
    conns[k] = f"tcp:127.0.0.1:{proxy.port}"
    out = tmp_path / "run"
    proc = start_planner(fly_command(mp, th, out, port, speedup=SPEEDUP, vehicles=conns))
    vs = th.emu.vehicles
    v = vs[k]
    try:
        wait_line(proc, "vehicles connected", 60)
        end = time.monotonic() + 60
        while not v.spray_fraction > 0:  # on a lane, AC_Sprayer pumping
            assert time.monotonic() < end and proc.poll() is None, "vehicle 4 never sprayed"
            time.sleep(0.005)
        proxy.cut = True
        t_cut, fs_params = v.t, (v.params["FS_GCS_ENABLE"], v.params["FS_GCS_TIMEOUT"])
        while v.spray_fraction > 0:
            assert v.t < t_cut + BOUND_S + 10, "pump still on long after the cut"
            time.sleep(0.005)
        t_off = v.t
        while v.armed:
            assert v.t < t_cut + GCS_TIMEOUT_S + 40, "vehicle 4 still armed after the cut"
            time.sleep(0.02)
        rc = proc.wait(60)  # the others fly the mission out
        _, err = proc.communicate()
    finally:
        if proc.poll() is None:
            proc.kill()
        proxy.close()
        th.stop()
    print(f"pump off {t_off - t_cut:.2f} s after the cut (bound {BOUND_S:g} s)")
    assert fs_params == (5.0, GCS_TIMEOUT_S)  # what prepare set and confirmed
    assert proxy.dropped_up > 0 and proxy.dropped > 0  # nothing passed either way
    assert t_off - t_cut <= BOUND_S, (t_cut, t_off)
    ev = [r for r in emulator_events(emu_log) if r["sysid"] == str(k + 1)]
    after = [(float(r["t_s"]), r["text"]) for r in ev if float(r["t_s"]) >= t_cut]
    fs = [(t, s) for t, s in after if s.startswith("gcs failsafe at")]
    assert fs, after
    t_fs = fs[0][0]
    assert GCS_TIMEOUT_S - 1.5 <= t_fs - t_cut <= GCS_TIMEOUT_S + 0.2  # heartbeats: 1 s apart
    assert any(s == "mode GUIDED->LAND gcs failsafe" for _, s in after), after
    touch = [s for _, s in after if s.startswith("touchdown")]
    assert touch and any(s.startswith("disarmed:") for _, s in after), after
    # it landed where it braked, not at home: within its stopping distance of the failsafe
    n0, e0, _ = (float(x) for x in fs[0][1].split(" at ")[1].split(","))
    with open(emu_log / "tracks.csv", newline="") as fh:
        rows = [r for r in csv.DictReader(fh) if r["sysid"] == str(k + 1)]
    last = rows[-1]
    n1, e1 = float(last["north_m"]), float(last["east_m"])
    assert math.hypot(n1 - n0, e1 - e0) < 15.0 and math.hypot(n1, e1) > 5.0, (n0, e0, n1, e1)
    assert float(last["alt_m"]) < 0.1 and last["armed"] == "0"
    with open(emu_log / "sprays.csv", newline="") as fh:
        sprays = list(csv.DictReader(fh))
    assert not [r for r in sprays if r["sysid"] == str(k + 1) and float(r["t_s"]) > t_cut + BOUND_S]
    others = {r["sysid"] for r in sprays if float(r["t_s"]) > t_cut + BOUND_S}
    assert others == {"1", "2", "3"}, others  # the other three sprayed on
    # the stop could not reach vehicle 4 (its link is still cut): the planner says so, exit 1
    assert rc == 1, err[-2000:]
    assert "pump-off at the stop was not confirmed by vehicle(s) 4 " in err, err[-2000:]
