"""The planner service end to end: `cropduster fly` (a subprocess) flying 4 emulated ArduCopters
hosting a mission's world, over real sockets on 127.0.0.1. The truths are the emulator's own:
its world's pest amount and spray log (sprays.csv), and the frames it received (its .tlogs);
the planner's logs are checked to be readable and complete, not trusted for safety."""

from __future__ import annotations

import numpy as np
import pytest
from shapely.geometry import Point

from cropduster.config import load_mission
from cropduster.simulation.world import TruthWorld
from tests.link_helpers import read_tlog
from tests.service_helpers import (
    decisions,
    field_polygons,
    fly_command,
    free_udp_port,
    planner_tlogs,
    readings_rows,
    run_planner,
    setpoints_from_tlog,
    start_world,
    write_mission,
)

SETPOINTS = ("SET_POSITION_TARGET_GLOBAL_INT",)  # what setpoints_from_tlog reads
PX4_SPEEDUP = 5.0  # MAVSDK offboard: keep its 20 Hz wall stream above PX4's 2 Hz (sim/README.md)


def uncontrolled_amount(mission_path, t_s: float) -> float:
    """The same world stepped without any spray to truth time t_s (linear between steps)."""
    w = TruthWorld(load_mission(mission_path))
    prev = (w.t_s, w.amount())
    while w.t_s < t_s - 1e-9:
        prev = (w.t_s, w.amount())
        w.step()
    return float(np.interp(t_s, [prev[0], w.t_s], [prev[1], w.amount()]))


def spray_rows(log_dir):
    import csv

    with open(log_dir / "sprays.csv", newline="") as fh:
        return list(csv.DictReader(fh))


@pytest.fixture(scope="module")
def flown(tmp_path_factory):
    """One 300 s flight of the test mission at speedup 25 (shared by the tests that read it)."""
    tmp = tmp_path_factory.mktemp("flown")
    mp = write_mission(tmp, t_end=300.0, figures=True)
    port = free_udp_port()
    th = start_world(mp, tmp / "emu", port)
    try:
        r = run_planner(fly_command(mp, th, tmp / "run", port))
        world = th.emu.world
        t_truth, controlled = world.model.t * world.ts, world.model.amount()
    finally:
        th.stop()
    return {"tmp": tmp, "mission": mp, "result": r, "t_truth": t_truth, "controlled": controlled}


@pytest.mark.slow
def test_fly_end_to_end_halves_the_pest_and_keeps_every_rule(flown):
    tmp_path, mp, r = flown["tmp"], flown["mission"], flown["result"]
    emu_log = tmp_path / "emu"
    t_truth, controlled = flown["t_truth"], flown["controlled"]
    assert r.returncode == 0, r.stderr
    baseline = uncontrolled_amount(mp, t_truth)
    # measured 2026-12-15: ~0.3 of the uncontrolled amount at the same truth time
    assert controlled <= 0.5 * baseline, (controlled, baseline, t_truth)

    field, zone = field_polygons()
    mission = load_mission(mp)
    inside = field.buffer(1e-6)
    # every setpoint the planner sent and every one the emulator received is inside the fence
    for sysid, msgs in planner_tlogs(tmp_path / "run", SETPOINTS).items():
        sp = setpoints_from_tlog(msgs)
        assert len(sp) > 50, (sysid, len(sp))
        assert all(inside.contains(Point(x, y)) for x, y in sp), sysid
    emu_tlogs = sorted(emu_log.glob("v*-c*.tlog"))
    assert len(emu_tlogs) >= 4
    received = 0
    for p in emu_tlogs:
        sp = setpoints_from_tlog(read_tlog(p, SETPOINTS))
        received += len(sp)
        assert all(inside.contains(Point(x, y)) for x, y in sp), p.name
    assert received > 200
    # no pump output whose footprint touches the no-spray zone (the emulator's spray log)
    rows = spray_rows(emu_log)
    assert len(rows) > 100
    radius = float(mission.vehicles.footprint_radius_m)
    over = [row for row in rows if Point(float(row["x_m"]), float(row["y_m"])).distance(zone) < radius]
    assert over == [], over[:3]
    assert all(field.contains(Point(float(r["x_m"]), float(r["y_m"]))) for r in rows)
    # the run directory: a decision per tick, every reading logged, the figures
    dec = decisions(tmp_path / "run")
    assert dec[-1]["t"] == pytest.approx(300.0, abs=1.0)
    assert sum(1 for d in dec if d.get("goal_update")) >= 25
    rows = readings_rows(tmp_path / "run")
    assert sum(r["status"] == "accepted" for r in rows) > 1000
    for name in ("summary.json", "total.png", "snapshots.png"):
        assert (tmp_path / "run" / name).stat().st_size > 0


@pytest.mark.slow
def test_demo_flies_the_demo_field_and_reports_the_truth(demo_run):
    import json

    out, r = demo_run  # its default speedup
    assert r.returncode == 0, r.stderr[-2000:]
    assert "final/peak" in r.stdout and "flown (the world's truth)" in r.stdout  # the screen
    s = json.loads((out / "summary.json").read_text())
    n = len(s["t"])
    assert n > 100 and len(s["amount_truth"]) == n and len(s["amount_estimate"]) == n
    assert s["t"][-1] == pytest.approx(600.0, abs=1.0)
    # measured 2026-12-15 at speedup 10: 0.22 flown vs 0.85 without control
    assert s["final_over_peak"] <= 0.5 * s["uncontrolled_final_over_peak"], s["final_over_peak"]
    # the planner's estimate follows the truth it never saw (readings only): measured on a
    # loaded machine, median 4.6 % and at worst 40 % off (in the fast fall, ~190 s) after 100 s
    est, tru = np.array(s["amount_estimate"]), np.array(s["amount_truth"])
    late = np.array(s["t"]) > 100
    err = np.abs(est[late] - tru[late]) / tru[late]
    assert np.median(err) <= 0.10 and np.max(err) <= 0.5, (np.median(err), np.max(err))
    for name in (
        "total.png",
        "snapshots.png",
        "field.gif",
        "decisions.jsonl",
        "readings.csv",
        "vehicle-1.tlog",
        "vehicle-4.tlog",
        "emulator/amount.json",
    ):
        assert (out / name).stat().st_size > 0, name


@pytest.mark.slow
def test_replay_of_a_recorded_flight_gives_byte_identical_decisions(flown, tmp_path):
    import csv
    import subprocess
    import sys

    # the recording up to the flight's 300 s: a planner that lagged on a loaded machine logged
    # readings received (on its mission clock) long after its last tick, and replay runs until
    # the last of them (measured: to 1412 s, 4.7x the ticks); quiet, this keeps every row
    src = tmp_path / "readings.csv"
    with open(flown["tmp"] / "run" / "readings.csv", newline="") as fh, open(src, "w", newline="") as out:
        rows = csv.reader(fh)
        w = csv.writer(out)
        head = next(rows)
        w.writerow(head)
        col = head.index("t_received_s")
        w.writerows(r for r in rows if float(r[col]) <= 300.0)
    # the two replays run side by side (independent processes: the same input, nothing shared)
    procs = [
        subprocess.Popen(
            [
                sys.executable,
                "-m",
                "cropduster",
                "replay",
                str(src),
                "--mission",
                str(flown["mission"]),
                "--out",
                str(tmp_path / f"replay-{k}"),
            ],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        for k in range(2)
    ]
    outs = []
    for k, proc in enumerate(procs):
        _, err = proc.communicate(timeout=240)
        assert proc.returncode == 0, err[-2000:]
        outs.append((tmp_path / f"replay-{k}" / "decisions.jsonl").read_bytes())
    assert outs[0] == outs[1]
    dec = [__import__("json").loads(line) for line in outs[0].decode().splitlines()]
    assert len(dec) > 500 and dec[-1]["t"] > 290
    # the replayed planner flew and sprayed: goals recomputed, pumps on for a while
    assert sum(1 for d in dec if d.get("goal_update")) >= 25
    assert sum(1 for d in dec if max(d["rates"]) > 0) > 100
    # every recorded reading went in again, with the same verdicts
    with open(src, newline="") as fh:
        rec = list(csv.DictReader(fh))
    again = readings_rows(tmp_path / "replay-0")
    assert len(rec) > 1000 and len(again) == len(rec)
    assert [r["status"] for r in again] == [r["status"] for r in rec]


def _landed(vehicles, timeout_s: float = 20.0) -> bool:
    """Every emulated vehicle disarmed on the ground (waits up to timeout_s wall)."""
    import time

    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        if all(not v.armed and v.alt < 0.3 for v in vehicles):
            return True
        time.sleep(0.05)
    return False


@pytest.mark.slow
def test_fly_px4_through_mavsdk_forwards_to_the_gcs_and_lands_at_the_end(tmp_path):
    """`fly --autopilot px4` (the mavsdk backend through its relay) on the emulator's PX4 flavour,
    with a pymavlink peer on --gcs-out and run.at_end = "land": it flies and sprays where it may,
    the peer sees every drone's HEARTBEAT and positions, and each lands (pump off first)."""
    from cropduster.link.codec import mavlink as M
    from cropduster_sim.px4 import OFFBOARD, PX4_AUTO, PX4_LAND
    from tests.service_helpers import GcsListener

    mp = write_mission(tmp_path, t_end=120.0, at_end="land")
    port = free_udp_port()
    emu_log = tmp_path / "emu"
    # MAVSDK streams offboard setpoints at 20 Hz wall: at speedup 5, 4 Hz simulated, above the
    # 2 Hz below which PX4's offboard-loss failsafe (RTL after COM_OF_LOSS_T) takes the drone
    th = start_world(mp, emu_log, port, autopilot="px4", speedup=PX4_SPEEDUP)
    gcs = GcsListener()
    try:
        r = run_planner(
            fly_command(
                mp,
                th,
                tmp_path / "run",
                port,
                "--autopilot",
                "px4",
                "--gcs-out",
                f"udpout:127.0.0.1:{gcs.port}",
                speedup=PX4_SPEEDUP,
            )
        )
        landed = _landed(th.emu.vehicles)
        modes = {v.sysid: v.px4_mode for v in th.emu.vehicles}
    finally:
        gcs.close()
        th.stop()
    assert r.returncode == 0, r.stderr[-3000:]
    import json

    s = json.loads((tmp_path / "run" / "summary.json").read_text())
    assert [v["autopilot"] for v in s["vehicles"]] == ["px4"] * 4
    assert all(v["ready"] for v in s["vehicles"]), s["vehicles"]
    # the emulator sprayed where the planner sent it, inside the field, never near the zone
    field, zone = field_polygons()
    rows = spray_rows(emu_log)
    assert len({r["sysid"] for r in rows}) >= 2 and len(rows) > 50
    assert all(field.contains(Point(float(r["x_m"]), float(r["y_m"]))) for r in rows)
    assert all(Point(float(r["x_m"]), float(r["y_m"])).distance(zone) >= 8.0 for r in rows)
    # it flew offboard setpoints, and at the end: pump off, then LAND to each drone in the air (what
    # the emulator received; one home for a refill at the end stays landed), and all landed
    got, landers = 0, set()
    for p in sorted(emu_log.glob("v*-c*.tlog")):
        msgs = read_tlog(p, ("SET_POSITION_TARGET_LOCAL_NED", "COMMAND_LONG", "COMMAND_INT"))
        got += sum(1 for m in msgs if m.get_type() == "SET_POSITION_TARGET_LOCAL_NED")
        cmds = [m for m in msgs if m.get_type() in ("COMMAND_LONG", "COMMAND_INT")]
        pump = [k for k, m in enumerate(cmds) if m.command == M.MAV_CMD_DO_SET_ACTUATOR]
        land = [k for k, m in enumerate(cmds) if m.command == M.MAV_CMD_NAV_LAND]
        if land:
            landers.add(int(p.name[1:].split("-")[0]))
            assert pump and pump[-1] < land[0] and cmds[pump[-1]].param1 == -1.0, p.name
    assert got > 100
    assert len(landers) >= 2 and landed, (landers, landed)
    # disarmed by landing, PX4 returns to the last mode asked for that allows arming (PX4 SITL)
    assert all(modes[i] == (OFFBOARD, 0) for i in landers), modes
    # the GCS peer saw every drone: its HEARTBEATs (LAND among them) and airborne positions
    beats = {}
    for m in gcs.msgs:
        if m.get_type() == "HEARTBEAT" and m.type != M.MAV_TYPE_GCS:
            beats.setdefault(m.get_srcSystem(), set()).add(m.custom_mode)
    land_mode = (PX4_AUTO << 16) | (PX4_LAND << 24)
    assert set(beats) == {1, 2, 3, 4} and all(land_mode in beats[i] for i in landers), beats
    where = {}
    for m in gcs.msgs:
        if m.get_type() == "GLOBAL_POSITION_INT":
            where.setdefault(m.get_srcSystem(), []).append(m.relative_alt)
    assert set(where) == {1, 2, 3, 4}
    assert all(len(a) > 20 and max(a) > 3000 for a in where.values()), where.keys()


def _mavproxy_caught_up(mav_dir, landing: set[int], timeout_s: float) -> bool:
    """Wait (up to timeout_s wall) until MAVProxy's tlogs hold a LAND HEARTBEAT (custom_mode 9)
    of every system in `landing`."""
    import time

    from cropduster.link.codec import mavlink as M

    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        seen = {
            m.get_srcSystem()
            for p in mav_dir.rglob("*.tlog")
            for m in read_tlog(p, ("HEARTBEAT",))
            if m.type != M.MAV_TYPE_GCS and m.custom_mode == 9
        }
        if landing <= seen:
            return True
        time.sleep(0.2)
    return False


@pytest.mark.slow
def test_gcs_out_to_mavproxy_tcp_sensors_through_a_gateway_drop_and_land_at_the_end(tmp_path):
    """One ArduPilot flight, three things about it. MAVProxy (headless, logging what it receives)
    as the --gcs-out peer sees every drone's heartbeats and positions. The readings come over a
    TCP line stream (`--sensors tcp:`) whose gateway drops the connection once: the planner
    reconnects, and readings from after the drop drive it. run.at_end = "land": pump off, then
    LAND, confirmed in HEARTBEAT, and every drone lands."""
    import subprocess
    import sys
    import time

    from cropduster.link.codec import mavlink as M
    from tests.service_helpers import SensorGateway

    mp = write_mission(tmp_path, t_end=40.0, at_end="land")
    gw = SensorGateway(drop_after=600)
    gcs_port = free_udp_port()
    mav_dir = tmp_path / "mavproxy"
    mav_dir.mkdir()
    # flushlogs: MAVProxy's tlog holds what it has read so far (it is read before MAVProxy stops)
    proxy = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "MAVProxy.mavproxy",
            f"--master=udpin:127.0.0.1:{gcs_port}",
            f"--state-basedir={mav_dir}",
            "--daemon",
            "--nowait",
            "--default-modules=link",
            "--cmd=set flushlogs True",
        ],
        stdin=subprocess.DEVNULL,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    emu_log = tmp_path / "emu"
    th = start_world(mp, emu_log, gw.udp_port)
    try:
        time.sleep(1.0)  # MAVProxy's socket is bound before the first frame goes out
        r = run_planner(
            fly_command(
                mp, th, tmp_path / "run", gw.port, "--gcs-out", f"udpout:127.0.0.1:{gcs_port}", sensors="tcp"
            )
        )
        landed = _landed(th.emu.vehicles)
        modes = [v.mode for v in th.emu.vehicles]
        # MAVProxy reads and logs behind the stream (far behind on a loaded machine) and drops
        # what it has not logged when terminated: it stops only once it has logged the final
        # HEARTBEAT of every drone in LAND, or after 30 s
        _mavproxy_caught_up(mav_dir, {i + 1 for i, m in enumerate(modes) if m == 9}, 30.0)
    finally:
        gw.close()
        th.stop()
        proxy.terminate()
        proxy.wait(15)
    assert r.returncode == 0, r.stderr[-2000:]
    # MAVProxy saw every drone: heartbeats (LAND in the last ones) and its own positions
    logs = list(mav_dir.rglob("*.tlog"))
    assert logs, list(mav_dir.rglob("*"))
    msgs = [m for p in logs for m in read_tlog(p, ("HEARTBEAT", "GLOBAL_POSITION_INT"))]
    beats = {}
    for m in msgs:
        if m.get_type() == "HEARTBEAT" and m.type != M.MAV_TYPE_GCS:
            beats.setdefault(m.get_srcSystem(), []).append(m.custom_mode)
    where = {}
    for m in msgs:
        if m.get_type() == "GLOBAL_POSITION_INT":
            where.setdefault(m.get_srcSystem(), []).append(m)
    assert set(beats) == {1, 2, 3, 4}
    assert set(where) == {1, 2, 3, 4}
    for sysid, ms in where.items():  # the positions MAVProxy saw are the drones' own, airborne
        assert len(ms) > 20, sysid
        assert max(m.relative_alt for m in ms) > 3000, sysid  # mm above home
    # the TCP stream: the gateway's drop said and survived; every line it sent logged by the
    # planner but those in flight at the drop and at the end; readings after the drop accepted
    assert gw.drops == 1 and gw.connections == 2, (gw.drops, gw.connections)
    assert "reconnected" in r.stderr
    rows = readings_rows(tmp_path / "run")
    assert 0.8 * gw.forwarded <= len(rows) <= gw.forwarded, (len(rows), gw.forwarded)
    accepted = [r for r in rows if r["status"] == "accepted"]
    # the only refusals are the gateway's backlogs, sent in a burst on each connection (it holds
    # what the emulator sent since its start: up to 140 s of readings, measured): their oldest are
    # past max_age_s ("stale"), and on the first, before the clock offset is learnt, the newest
    # look early ("future", 0-32 measured). Never "clock": a backlog's delay only lowers its
    # sensors' bounds (tests/sensors/test_sensor_clock.py)
    refused = [r for r in rows if r["status"] != "accepted"]
    assert {r["reason"] for r in refused} <= {"stale", "future"}
    t_drop = float(rows[600 - 1]["t_received_s"])  # the gateway's 600th line came before the drop
    assert all(float(r["t_received_s"]) <= t_drop for r in refused if r["reason"] == "future")
    assert len(accepted) > 600 + 500  # after the drop: more than four sensor periods' worth
    dec = decisions(tmp_path / "run")
    assert dec[-1]["estimate"]["points"] > 0 and any(max(d["rates"]) > 0 for d in dec)
    # LAND at the end, pump off first, to each drone in the air (what each vehicle received),
    # confirmed in the HEARTBEATs MAVProxy saw, and all landed
    landers = set()
    for p in sorted(emu_log.glob("v*-c*.tlog")):
        cmds = read_tlog(p, ("COMMAND_LONG",))
        land = [k for k, m in enumerate(cmds) if m.command == M.MAV_CMD_DO_SET_MODE and int(m.param2) == 9]
        pump = [k for k, m in enumerate(cmds) if m.command == M.MAV_CMD_DO_SET_SERVO]
        if land:
            landers.add(int(p.name[1:].split("-")[0]))
            assert pump and pump[-1] < land[0] and int(cmds[pump[-1]].param2) == 1000, p.name
    assert len(landers) >= 2 and landed, (landers, landed)
    assert all(modes[i - 1] == 9 and 9 in beats[i] for i in landers), (modes, landers)
