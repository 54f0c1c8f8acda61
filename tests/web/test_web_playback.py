"""The playback of a recorded run (tests/data/web-run) against its own files read another way:
positions and pump by pymavlink straight from the tlogs, the mission clock against the
vehicles' own clocks, interventions, the grids, the coverage, the Voronoi cells, the JSON."""

from __future__ import annotations

import argparse
import json
import struct
from functools import lru_cache

import numpy as np
import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from cropduster.config import load_mission
from cropduster.errors import ConfigError
from cropduster.web.coverage import AppliedCoverage
from cropduster.web.playback import RunPlayback
from cropduster.web.state import to_json
from tests.web.test_web_fixture import FIXTURE, MISSION, T_END_S

PUMP_SERVO = 9


@lru_cache(maxsize=1)
def playback() -> RunPlayback:
    return RunPlayback(FIXTURE, load_mission(MISSION))


@lru_cache(maxsize=8)
def tlog_truth(sysid: int) -> dict[str, np.ndarray]:
    """Positions (local m), pump PWM and the vehicle's boot clock from vehicle-<sysid>.tlog by
    pymavlink's own parser, stamped in wall seconds: the test's reference, not the code's."""
    origin = load_mission(MISSION).field.origin
    data = (FIXTURE / f"vehicle-{sysid}.tlog").read_bytes()
    mav = mavlink2.MAVLink(None)
    mav.robust_parsing = True
    pos, pwm, i = [], [], 0
    while i < len(data):
        (us,) = struct.unpack_from(">Q", data, i)
        i += 8
        n = (12 + data[i + 1] + (13 if data[i + 2] & 1 else 0)) if data[i] == 0xFD else 8 + data[i + 1]
        for m in mav.parse_buffer(data[i : i + n]) or []:
            if m.get_srcSystem() != sysid:
                continue
            if m.get_type() == "GLOBAL_POSITION_INT" and (m.lat or m.lon):
                x, y, _ = origin.to_enu(m.lat / 1e7, m.lon / 1e7, origin.alt_m)
                pos.append((us / 1e6, x, y, m.time_boot_ms / 1e3))
            elif m.get_type() == "SERVO_OUTPUT_RAW":
                pwm.append((us / 1e6, getattr(m, f"servo{PUMP_SERVO}_raw")))
        i += n
    return {"pos": np.array(pos), "pwm": np.array(pwm)}


def reference_at(sysid: int, t_mission: float, pb: RunPlayback) -> tuple[np.ndarray, bool]:
    """The tlog's last position and pump (PWM above 1000) at or before mission time t (its first
    record before the first: a vehicle on the ground, its pump off)."""
    ref = tlog_truth(sysid)
    wall = pb.wall_t0 + t_mission / pb.speedup
    j = max(int(np.searchsorted(ref["pos"][:, 0], wall, side="right")) - 1, 0)
    k = max(int(np.searchsorted(ref["pwm"][:, 0], wall, side="right")) - 1, 0)
    return ref["pos"][j, 1:3], bool(ref["pwm"][k, 1] > 1000)


def test_the_mission_clock_agrees_across_vehicles_and_with_their_own_clocks():
    from cropduster.web.tracks import read_tlog, wall_at_mission_zero

    pb = playback()
    sp = np.array([d["setpoints_m"] for d in pb.decisions])
    zeros = [
        wall_at_mission_zero(
            read_tlog(FIXTURE / f"vehicle-{s}.tlog", pb.mission.field.origin, 9),
            pb.ticks,
            sp[:, i],
            pb.speedup,
        )
        for i, s in enumerate((1, 2, 3, 4))
    ]
    assert None not in zeros
    assert (max(zeros) - min(zeros)) * pb.speedup < 0.02  # four tlogs, one mission clock (mission s)
    for s in (1, 2, 3, 4):
        p = tlog_truth(s)["pos"]
        boot_minus_mission = p[:, 3] - (p[:, 0] - pb.wall_t0) * pb.speedup
        assert np.ptp(boot_minus_mission) < 0.1  # no drift, no jump against the vehicle's clock


def test_drone_positions_and_pumps_are_the_tlogs():
    pb = playback()
    pumps_seen = set()
    for t in np.arange(2.0, T_END_S + 0.01, 0.7):
        st = pb.state_at(float(t))
        assert st.t_s == pytest.approx(t)
        for d in st.drones:
            want, pump = reference_at(d.sysid, float(t), pb)
            assert np.hypot(d.x_m - want[0], d.y_m - want[1]) < 1.0
            assert d.pump == pump
            pumps_seen.add((d.index, pump))
    assert pumps_seen == {(i, p) for i in range(4) for p in (False, True)}


def test_interventions_are_listed_once_when_they_start_newest_first():
    pb = playback()
    log = pb.state_at(45.0).interventions
    assert [iv.t_s for iv in log] == sorted((iv.t_s for iv in log), reverse=True)
    off_field = [iv for iv in log if iv.rule == "footprint_off_field"]
    assert sorted(iv.vehicle for iv in off_field if iv.t_s == 40.0) == [0, 1, 2, 3]
    assert all(iv.t_s <= 45.0 for iv in log)
    assert not [iv for iv in pb.state_at(39.0).interventions if iv.rule == "footprint_off_field"]


def test_the_grids_change_the_coverage_builds_and_the_truth_is_there():
    pb = playback()
    sums, cover = [], []
    for t in (10.0, 30.0, 50.0, 70.0):
        h = pb.heat_at(t)
        sums.append(sum(v for v in h.estimate.values if v is not None))
        cover.append(sum(v for v in h.coverage.values if v is not None))
        assert h.truth is not None and h.estimate.nx == 60 and h.estimate.ny == 45
    assert len(set(np.round(sums, 3))) == 4  # the heat map moves
    assert cover[:2] == [0.0, 0.0] and 0 < cover[2] < cover[3]  # first pump on at 46 s


def test_state_and_heat_are_strict_json():
    pb = playback()
    for t in (0.0, 35.0, 70.0):
        for kind, obj in (("state", pb.state_at(t)), ("heat", pb.heat_at(t))):
            msg = json.loads(to_json(kind, obj), parse_constant=lambda c: pytest.fail(c))
            assert msg["type"] == kind
    assert json.loads(to_json("run", pb.meta()))["data"]["t_end_s"] == T_END_S


def test_voronoi_cells_hold_their_goals_and_tile_the_field():
    from shapely.geometry import Point, Polygon

    pb = playback()
    st = pb.state_at(60.0)
    cells = [Polygon(c) for c in st.cells]
    for g, c in zip(st.goals, cells, strict=True):
        assert c.buffer(1e-6).contains(Point(g))
    assert sum(c.area for c in cells) == pytest.approx(pb.mission.field.polygon.area, rel=1e-3)


def test_coverage_paints_a_disc_of_the_footprint():
    cov = AppliedCoverage((0, 0, 100, 100), (10, 10), radius_m=20.0)
    cov.add(np.array([[50.0, 50.0], [np.nan, np.nan]]), [0.5, 1.0], 2.0)
    centres = np.arange(10) * 10 + 5.0
    d = np.hypot(*np.meshgrid(centres - 50.0, centres - 50.0))
    assert np.array_equal(cov.values, np.where(d <= 20.0, 1.0, 0.0))


def test_view_finds_the_mission_and_refuses_bad_input(tmp_path):
    from cropduster.cli import view

    p = argparse.ArgumentParser()
    view.configure(p)
    assert view.find_mission(FIXTURE, None) == MISSION  # summary.json names demo-field
    with pytest.raises(ConfigError, match="--web"):
        view.run(p.parse_args([str(FIXTURE), "--web", "nowhere"]))
    with pytest.raises(ConfigError, match="decisions.jsonl"):
        view.run(p.parse_args([str(tmp_path), "--mission", str(MISSION)]))


def test_view_serves_the_run_to_its_end_and_stops_on_a_signal():
    import os
    import signal
    import subprocess
    import sys
    import urllib.request

    code = (
        "import argparse, sys; from cropduster.cli import view; p = argparse.ArgumentParser(); "
        "view.configure(p); sys.exit(view.run(p.parse_args(sys.argv[1:])))"
    )
    proc = subprocess.Popen(
        [
            sys.executable,
            "-c",
            code,
            str(FIXTURE),
            "--web",
            "127.0.0.1:0",
            "--web-token",
            "tk",
            "--speed",
            "7",
        ],
        stdout=subprocess.PIPE,
        text=True,
        env=dict(os.environ, PYTHONUNBUFFERED="1"),
    )
    try:
        line = proc.stdout.readline()
        assert line.startswith("cropduster view: http://127.0.0.1:") and line.rstrip().endswith("/?token=tk")
        base = line.split()[-1].split("/?")[0]
        meta = json.load(urllib.request.urlopen(f"{base}/api/run?token=tk", timeout=10))["data"]
        assert (meta["mode"], meta["speed"], meta["t_end_s"]) == ("playback", 7.0, T_END_S)
        end = json.load(urllib.request.urlopen(f"{base}/api/frame?t=1e9&heat=1&token=tk", timeout=10))
        st, pb = end["data"]["state"], playback()
        assert st["t_s"] == T_END_S and end["data"]["heat"]["coverage"]["vmax"] > 0
        for d in st["drones"]:
            want, _ = reference_at(d["sysid"], T_END_S, pb)
            assert np.hypot(d["x_m"] - want[0], d["y_m"] - want[1]) < 1.0
        proc.send_signal(signal.SIGINT)
        assert proc.wait(timeout=20) == 0
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
