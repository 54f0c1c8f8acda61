"""The planner service under faults, against the emulator over real sockets on 127.0.0.1: a
drone's telemetry cut mid-flight, tanks running dry (refill cycles), an abrupt SIGKILL of a
signed flight and a planner with the wrong key, a SIGTERM. The pump and the refill are read from
the emulator (its vehicles and logs), not from the planner."""

from __future__ import annotations

import json
import signal
import sys
import time

import numpy as np
import pytest

from tests.link_helpers import read_tlog
from tests.service_helpers import (
    SPEEDUP,
    CutProxy,
    decisions,
    emulator_events,
    free_udp_port,
    readings_rows,
    run_planner,
    start_planner,
    start_world,
    wait_line,
    write_mission,
)

CUT_SPEEDUP = 10.0


def _command(mp, conns, out, port, *extra, speedup=SPEEDUP):
    cmd = [
        sys.executable,
        "-m",
        "cropduster",
        "fly",
        str(mp),
        "--sensors",
        f"udp:127.0.0.1:{port}",
        "--out",
        str(out),
        "--speedup",
        str(speedup),
    ]
    for c in conns:
        cmd += ["--vehicle", c]
    return cmd + [str(x) for x in extra]


def _decisions_so_far(out) -> list[dict]:
    """decisions.jsonl of a running planner (flushed per tick; a torn last line is left out)."""
    try:
        lines = (out / "decisions.jsonl").read_text().splitlines()
    except FileNotFoundError:
        return []
    got = []
    for line in lines:
        try:
            got.append(json.loads(line))
        except json.JSONDecodeError:
            break
    return got


def _rejoined(dec: list[dict], k: int) -> bool:
    """Vehicle k left the coverage after being in it, and was back in it 25 s later."""
    t_in = next((d["t"] for d in dec if d["in_coverage"][k]), None)
    t_out = next(
        (d["t"] for d in dec if t_in is not None and d["t"] > t_in and not d["in_coverage"][k]), None
    )
    return t_out is not None and any(d["in_coverage"][k] for d in dec if d["t"] > t_out + 25)


@pytest.mark.slow
def test_link_cut_turns_the_pump_off_the_others_cover_and_sigterm_stops_pump_off_before_rtl(tmp_path):
    """One flight at speedup 10. Cutting one drone's telemetry turns its pump off within 2 s and
    the others' goals cover its area; when the link returns it rejoins. Then SIGTERM, while
    pumps run: exit 0, every pump off and every drone in RTL (the emulator's own state), and in
    what each vehicle received the last pump command (off) comes before the RTL."""
    from cropduster.link.codec import mavlink as M

    mp = write_mission(tmp_path, t_end=160.0)
    port = free_udp_port()
    # 2 s of mission time is 80 ms of wall at speedup 25: speedup 10 leaves the bound to the
    # planner, not to the scheduler of a loaded test machine
    emu_log = tmp_path / "emu"
    th = start_world(mp, emu_log, port, speedup=CUT_SPEEDUP)
    k = 3  # sysid 4 starts nearest the hotspot: it sprays early
    proxy = CutProxy(th.addresses[k][1])
    conns = [f"tcp:127.0.0.1:{p}" for _, p in th.addresses]
    conns[k] = f"tcp:127.0.0.1:{proxy.port}"
    out = tmp_path / "run"
    proc = start_planner(_command(mp, conns, out, port, speedup=CUT_SPEEDUP))
    vs = th.emu.vehicles
    v = vs[k]
    try:
        wait_line(proc, "vehicles connected", 60)
        end = time.monotonic() + 60
        while not (v.spray_fraction > 0 and v.t > 60.0):  # spraying, well after control starts
            assert time.monotonic() < end and proc.poll() is None, "vehicle 4 never sprayed"
            time.sleep(0.01)
        proxy.cut = True
        t_cut = v.t
        while v.spray_fraction > 0:
            assert v.t < t_cut + 10.0, "pump still on 10 s after the cut"
            time.sleep(0.005)
        t_off = v.t
        while v.t < t_cut + 30.0:
            time.sleep(0.05)
        proxy.cut = False  # the link returns
        end = time.monotonic() + 60  # rejoined (the planner's own log), and pumps running
        while not (_rejoined(_decisions_so_far(out), k) and sum(x.spray_fraction > 0 for x in vs) >= 2):
            assert time.monotonic() < end and proc.poll() is None, "no rejoin with pumps on"
            time.sleep(0.05)
        proc.send_signal(signal.SIGTERM)
        _, err = proc.communicate(timeout=60)
        time.sleep(0.5)
        state = [(x.mode, x.spray_fraction) for x in vs]
    finally:
        if proc.poll() is None:
            proc.kill()
        proxy.close()
        th.stop()
    assert proc.returncode == 0, err[-2000:]
    # measured 2026-12-15: the pump off 1.14-1.30 s after the cut (link_timeout_s = 1 s, the
    # service watchdog checks every 0.1 s)
    print(f"pump off {t_off - t_cut:.2f} s after the cut")
    assert t_off - t_cut <= 2.0, (t_cut, t_off)
    dec = decisions(out)
    # the planner's mission clock started after the emulator's: align on the cut by its verdict
    t_in = next(d["t"] for d in dec if d["in_coverage"][k])
    out_at = [d["t"] for d in dec if not d["in_coverage"][k] and d["t"] > t_in]
    assert out_at, "vehicle 4 never left the coverage"
    t_out = out_at[0]
    lost = [e for d in dec if d["t"] == t_out for e in d.get("events", [])]
    assert {"vehicle": k, "kind": "exclude", "reason": "link lost"} in lost
    before = [d for d in dec if d.get("goal_update") and d["t"] < t_out]
    after = [d for d in dec if d.get("goal_update") and t_out <= d["t"] < t_out + 25]
    assert before and after
    lost_goal = np.array(before[-1]["goals_m"][k])

    def nearest_other(d) -> float:
        g = np.array(d["goals_m"])
        return float(min(np.hypot(*(g[i] - lost_goal)) for i in range(4) if i != k))

    # the others move in: the nearest other goal to the lost drone's area comes closer (measured
    # 3.0-6 m closer; the margin of 1 m is above the goal jitter between two goal updates, which
    # is a few decimetres once the CVT has converged)
    assert nearest_other(after[-1]) < nearest_other(before[-1]) - 1.0, (
        nearest_other(before[-1]),
        nearest_other(after[-1]),
    )
    assert any(d["in_coverage"][k] for d in dec if d["t"] > t_out + 25), "never rejoined"
    # the stop: RTL with pumps off, by the emulator's own state; the run directory says so
    assert state == [(6, 0.0)] * 4, state
    s = json.loads((out / "summary.json").read_text())
    assert s["stopped_by"] == "stop" and s["t_end_s"] < 160.0
    assert dec[-1]["t"] == pytest.approx(s["t_end_s"])
    # in what each vehicle received, the last pump command (off) comes before the RTL
    for p in sorted(emu_log.glob("v*-c*.tlog")):
        cmds = read_tlog(p, ("COMMAND_LONG",))
        rtl = [j for j, m in enumerate(cmds) if m.command == M.MAV_CMD_DO_SET_MODE and int(m.param2) == 6]
        pump = [j for j, m in enumerate(cmds) if m.command == M.MAV_CMD_DO_SET_SERVO]
        assert rtl and pump and pump[-1] < rtl[-1], p.name  # the last RTL: the stop's
        assert int(cmds[pump[-1]].param2) == 1000  # SERVO9_MIN of the spray drone


@pytest.mark.slow
def test_dry_tank_goes_home_is_refilled_and_rejoins(tmp_path):
    # the proportional law sprays whatever is left (the paper's law tapers with the payload
    # and never quite empties a tank)
    mp = write_mission(tmp_path, t_end=280.0, payload=1.0, refill_s=10.0, law="proportional", k=5.0)
    # the dry-tank cycle (refill_below 0, no [refill]): RTL home when empty
    margin = "fence_margin_m = 3.0\n"
    mp.write_text(mp.read_text().replace(margin, margin + "refill_below = 0\n"))
    port = free_udp_port()
    th = start_world(mp, tmp_path / "emu", port)
    try:
        r = run_planner([*map(str, _fly(mp, th, tmp_path / "run", port))])
    finally:
        th.stop()
    assert r.returncode == 0, r.stderr[-2000:]
    ev = emulator_events(tmp_path / "emu")
    refilled = [e for e in ev if "tank refilled" in e["text"]]
    assert refilled, ev[-10:]
    sysid = refilled[0]["sysid"]
    t_refill = float(refilled[0]["t_s"])
    t_rtl = max(
        float(e["t_s"])
        for e in ev
        if e["sysid"] == sysid and e["text"] == "mode GUIDED->RTL" and float(e["t_s"]) < t_refill
    )
    import csv

    with open(tmp_path / "emu" / "tracks.csv", newline="") as fh:
        rows = [r for r in csv.DictReader(fh) if r["sysid"] == sysid]
    full = max(float(r["tank_l"]) for r in rows)
    # sent home with its tank dry by the planner's own count (ArduPilot reports no tank level):
    # the emulator's tank then held 3.6 % unloaded, up to 34 % on a loaded machine, where the
    # emulator's own clock drops time its physics could not step (it pumped less than flown)
    at_rtl = min(rows, key=lambda r: abs(float(r["t_s"]) - t_rtl))
    print(f"emulator tank at the RTL: {float(at_rtl['tank_l']) / full:.1%}")
    assert float(at_rtl["tank_l"]) <= 0.5 * full, at_rtl
    # between RTL and the refill: pump off, then landed and disarmed at home
    mid = [r for r in rows if t_rtl + 1.0 < float(r["t_s"]) < t_refill]
    assert mid and all(float(r["spray_fraction"]) == 0 for r in mid)
    landed = [r for r in mid if r["armed"] == "0"]
    assert landed and all(np.hypot(float(r["north_m"]), float(r["east_m"])) < 3.0 for r in landed)
    # ... and then it flew and sprayed again from the refilled tank
    with open(tmp_path / "emu" / "sprays.csv", newline="") as fh:
        again = [r for r in csv.DictReader(fh) if r["sysid"] == sysid and float(r["t_s"]) > t_refill]
    assert len(again) > 10
    later = [r for r in rows if float(r["t_s"]) > t_refill and float(r["alt_m"]) > 3.0]
    assert later
    # the planner saw it: RTL, takeoff, back in the coverage
    dec = decisions(tmp_path / "run")
    kinds = [(e["vehicle"], e["kind"]) for d in dec for e in d.get("events", [])]
    i = int(sysid) - 1
    assert (i, "rtl") in kinds and (i, "takeoff") in kinds
    why = {e["reason"] for d in dec for e in d.get("events", []) if e["vehicle"] == i and e["kind"] == "rtl"}
    assert why == {"tank empty: refill at home"}
    joins = [
        (d["t"], e["reason"])
        for d in dec
        for e in d.get("events", [])
        if e["vehicle"] == i and e["kind"] == "include"
    ]
    t_rtl = min(d["t"] for d in dec for e in d.get("events", []) if e["vehicle"] == i and e["kind"] == "rtl")
    assert joins and joins[0][1] == "joins" and joins[0][0] < t_rtl, joins  # at the start
    assert any(t > t_rtl and why == "rejoins" for t, why in joins), joins  # and after the refill


def _fly(mp, th, out, port, *extra):
    return _command(mp, [f"tcp:127.0.0.1:{p}" for _, p in th.addresses], out, port, *extra)


KEY = "42" * 32


@pytest.mark.slow
def test_signed_flight_killed_mid_flight_leaves_every_log_readable_and_a_wrong_key_obeys_nothing(tmp_path):
    """One signed flight, SIGKILLed while it sprays: with the right key every vehicle took off and
    took the planner's setpoints, and every log of the killed run reads back to within a second
    of the kill. Then a planner with a wrong key: one line naming the signature failure, exit 2,
    and the vehicles obeyed nothing it sent."""
    mp = write_mission(tmp_path, t_end=300.0)
    port = free_udp_port()
    th = start_world(mp, tmp_path / "emu", port, signing_key=bytes.fromhex(KEY))
    vs = th.emu.vehicles
    out = tmp_path / "run"
    proc = start_planner(_fly(mp, th, out, port, "--signing-key", KEY))
    try:
        wait_line(proc, "vehicles connected", 60)
        end = time.monotonic() + 60
        while not any(v.spray_fraction > 0 for v in vs):
            assert time.monotonic() < end
            time.sleep(0.02)
        time.sleep(2.0)  # mid-flight: ~50 s of mission after the first spray
        proc.send_signal(signal.SIGKILL)
        proc.wait(10)
        t_kill = time.time()
        t_mark = max(v.t for v in vs)
        bad = run_planner(
            _fly(mp, th, tmp_path / "bad", port, "--signing-key", "17" * 32, "--connect-timeout", "10")
        )
        stats = th.emu.stats()
        events = [(v.sysid, t, e) for v in vs for t, e in v.events]
    finally:
        if proc.poll() is None:
            proc.kill()
        th.stop()
    assert proc.returncode == -signal.SIGKILL
    # the right key: every vehicle armed, took off and took the planner's setpoints
    took_off = {s for s, t, e in events if e.startswith("takeoff") and t < t_mark}
    assert took_off == {1, 2, 3, 4}, events
    tlogs = {p.name: read_tlog(p) for p in sorted(out.glob("vehicle-*.tlog"))}
    sent = [m for msgs in tlogs.values() for m in msgs if m.get_type() == "SET_POSITION_TARGET_GLOBAL_INT"]
    assert len(sent) > 20
    # the killed run's logs: every line parses; the decisions go on to within a second (of
    # mission time per wall) of the kill, and so do the tlogs
    dec = decisions(out)
    assert len(dec) > 50 and dec[-1]["t"] < 300.0
    rows = readings_rows(out)
    assert rows and all(r["status"] in ("accepted", "rejected") for r in rows)
    assert float(rows[-1]["t_received_s"]) >= dec[-1]["t"] - 2 * SPEEDUP * 1.0
    assert len(tlogs) == 4
    for name, msgs in tlogs.items():
        assert len(msgs) > 100, name
        last = max(m._timestamp for m in msgs)
        assert t_kill - last < 1.0, (name, t_kill - last)
    assert not (out / "summary.json").exists() or json.loads((out / "summary.json").read_text())
    # the wrong key: one line naming the signature failure, exit 2 ...
    assert bad.returncode == 2, bad.stderr
    lines = bad.stderr.strip().splitlines()
    assert len(lines) == 1 and "signature" in lines[0], bad.stderr
    # ... and the emulator obeyed nothing it sent: frames rejected, no arming, no mode change
    assert stats.get("signing:badsig", 0) > 0, stats
    late = [
        (s, t, e)
        for s, t, e in events
        if t > t_mark + 1.0 and (e == "armed" or "->GUIDED" in e or e.startswith("takeoff"))
    ]
    assert late == []
