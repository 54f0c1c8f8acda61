"""A refill trip's arrival at the station (cropduster.refills `Trip`, the progress watchdog of
cropduster.link.progress): the trip brakes into the station, a drone that overshoots and comes
back has progressed, and one that ignores its targets on the way is still flagged.

Truths used: the trapezoid's own kinematics (distance, duration and deceleration of a braked
trip), an analytic overshoot-and-return track, and over real sockets the emulator's own record
(its events.csv and tracks.csv) and the targets it dropped.
"""

from __future__ import annotations

import json
import math
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from shapely.geometry import Polygon

from cropduster.guidance.routes import route_inside
from cropduster.link.progress import ProgressWatch
from cropduster.refills import Trip
from tests.service_helpers import decisions, emulator_events, free_udp_port, run_planner, start_world, tracks
from tests.service_helpers import write_mission as write_service_mission

SPEEDUP = 25.0
# the braked arrival needs a planner that keeps up: at 25x a loaded machine's lagged 1.2 s, and
# its drone chased the trip's end at 10 m/s
ARRIVAL_SPEEDUP = 10.0
HOME = (15.0, 8.0)  # the one drone's home
STATION = (105.0, 75.0)  # its tender, across the field: a long trip there at full speed
TRIP_SPEED_M_S = 8.0  # that full speed: unbraked, 8 m/s at the station carries a drone 15 m on
OVERSHOOT_M = 5.0  # braked into the station, it stays this near once there (measured: 2.0 m)


def test_a_trip_speeds_up_and_brakes_into_its_end_at_the_given_acceleration() -> None:
    poly = Polygon([(0, 0), (200, 0), (200, 100), (0, 100)])
    route = route_inside(poly, np.array([10.0, 10.0]), 6.0, start=np.array([110.0, 10.0]))
    trip = Trip(route, 5.0, 2.0)
    # 100 m at 6 m/s, 2 m/s^2 each way: 9 m in 3 s to full speed, 82 m in 13.67 s, 9 m in 3 s
    assert trip.duration == pytest.approx(3.0 + 82.0 / 6.0 + 3.0)
    dt = 0.01
    ts = np.arange(5.0, 5.0 + trip.duration + 1.0, dt)
    xs = np.array([trip.position(float(t))[0] for t in ts])
    v = -np.diff(xs) / dt
    assert v.max() == pytest.approx(6.0, abs=1e-6) and v[0] < 0.02  # from a standstill
    assert np.all(np.abs(np.diff(v)) / dt <= 2.0 + 1e-6)  # never harder than the acceleration
    assert xs[-1] == pytest.approx(10.0) and xs.min() >= 10.0 - 1e-9  # stops on its end
    end = int(round(trip.duration / dt))
    assert v[end - 2] < 0.05 and v[end + 5] == 0.0  # slow into the end, still after it
    short = Trip(route_inside(poly, np.array([10.0, 10.0]), 6.0, start=np.array([14.0, 10.0])), 0.0, 2.0)
    # 4 m: too short for 6 m/s, a triangle peaking at sqrt(a L) = 2.83 m/s: 2 x 1.41 s
    assert short.duration == pytest.approx(2.0 * math.sqrt(2.0))
    assert short.position(9.0)[0] == pytest.approx(10.0)
    assert short.position(math.sqrt(2.0))[0] == pytest.approx(12.0)  # half way at half time


def _watch(track: list[tuple[float, tuple[float, float, float]]], target: tuple[float, float, float]) -> list:
    """The verdicts of a 5 s, 1 m, 1.5 m watch (the links' defaults) along `track`."""
    w = ProgressWatch(window_s=5.0, min_progress_m=1.0, arrive_radius_m=1.5, speedup=1.0)
    return [v for t, p in track if (v := w.check(p, target, "GUIDED", t)) is not None]


def test_an_overshoot_and_return_is_progress_a_drone_standing_still_is_not() -> None:
    """The station at the origin: the drone passes it eastward at 5 m/s, braking at 2.5 m/s^2
    out to 5 m, then comes back at 1 m/s; a 10 Hz watch, as the link's stream checks it."""
    target = (0.0, 0.0, 4.0)
    track = []
    for k in range(0, 120):
        t = 0.1 * k
        x = 5.0 * t - 1.25 * t * t if t <= 2.0 else 5.0 - 1.0 * (t - 2.0)  # out 5 m, back at 1 m/s
        track.append((t, (x, 0.0, 4.0)))
    verdicts = _watch(track, target)
    assert verdicts and all(ok for ok, _ in verdicts), verdicts  # only "at target" and progress
    # the same window's ends 0.3 m apart with the drone never moving: no progress
    still = [(0.1 * k, (1.7, 0.0, 4.0)) for k in range(0, 120)]
    bad = _watch(still, target)
    assert bad and not bad[0][0] and "moved 0.0 m" in bad[0][1], bad


def _one_drone_mission(tmp_path: Path) -> Path:
    """The service tests' field, one drone, a small tank refilled after 5 s at a tender
    across the field from its home."""
    p = write_service_mission(tmp_path, t_end=110.0, payload=0.15, refill_s=5.0, law="original", k=3.0)
    homes = "initial_m = [[15.0, 8.0], [35.0, 8.0], [55.0, 8.0], [75.0, 8.0]]"
    text = p.read_text().replace("count = 4\n", "count = 1\n").replace(homes, f"initial_m = [{list(HOME)}]")
    text = text.replace("fence_margin_m = 3.0\n", "fence_margin_m = 3.0\nrefill_below = 0.15\n")
    text = text.replace("max_speed_m_s = 6.0", f"max_speed_m_s = {TRIP_SPEED_M_S}")
    p.write_text(text + f"[refill]\nstation_m = {list(STATION)}\n")
    return p


def _fly(
    tmp_path: Path, mp: Path, ignore_trip: bool, speedup: float = SPEEDUP
) -> tuple[Any, Path, Path, int]:
    """`cropduster fly` of the one-drone mission against the emulator; with `ignore_trip` the
    emulated vehicle drops every target once the trip's setpoints near its cruise speed (over
    0.8 x 8 m/s of feed-forward: the coverage's are far slower), silently, staying in GUIDED."""
    port = free_udp_port()
    emu, out = tmp_path / "emu", tmp_path / "run"
    th = start_world(mp, emu, port, speedup=speedup)
    dropped = [0]
    if ignore_trip:
        vehicle: Any = th.emu.vehicles[0]  # its setpoint handler wrapped (sim/messages.py)
        apply = vehicle._setpoint

        def deaf(sp: Any) -> None:
            if dropped[0] or (sp.vel is not None and math.hypot(sp.vel[0], sp.vel[1]) > 0.8 * TRIP_SPEED_M_S):
                dropped[0] += 1
                return
            apply(sp)

        vehicle._setpoint = deaf
    try:
        conns = [x for _, p in th.addresses for x in ("--vehicle", f"tcp:127.0.0.1:{p}")]
        cmd = [sys.executable, "-m", "cropduster", "fly", str(mp), "--sensors", f"udp:127.0.0.1:{port}"]
        r = run_planner([*cmd, "--out", str(out), "--speedup", str(speedup), *conns], timeout=120)
    finally:
        th.stop()
    return r, emu, out, dropped[0]


def _no_progress(out: Path) -> list[tuple[float, dict]]:
    """Every no_progress intervention of the run, with its tick's mission time."""
    ivs = [(d["t"], iv) for d in decisions(out) for iv in d.get("interventions", [])]
    return [(t, iv) for t, iv in ivs if iv["rule"] == "no_progress"]


def test_a_refill_trip_over_real_sockets_lands_at_the_station_with_no_no_progress(tmp_path: Path) -> None:
    r, emu, out, _ = _fly(tmp_path, _one_drone_mission(tmp_path), ignore_trip=False, speedup=ARRIVAL_SPEEDUP)
    assert r.returncode == 0, r.stderr[-2000:]
    lands = [(d["t"], e) for d in decisions(out) for e in d.get("events", []) if e["kind"] == "land"]
    assert lands and lands[0][1]["reason"] == "at the refill station", lands
    assert any("tank refilled" in e["text"] for e in emulator_events(emu))  # the crew's, there
    summary = json.loads((out / "summary.json").read_text())
    assert summary["refills"][0] >= 1, summary["refills"]
    assert not _no_progress(out), _no_progress(out)
    # the emulator's track (1 Hz, metres east/north of home): once at the station, it stays
    # near it until it lands (unbraked, the trip's end at 8 m/s carried it 15 m past it)
    rel = np.subtract(STATION, HOME)
    rows = [r for r in tracks(emu) if r["armed"] == "1"]
    d = [float(np.hypot(float(r["east_m"]) - rel[0], float(r["north_m"]) - rel[1])) for r in rows]
    there = next(k for k, x in enumerate(d) if x <= 1.5)
    landing = next(k for k in range(there, len(rows)) if rows[k]["mode"] == "9")
    assert max(d[there:landing]) < OVERSHOOT_M, (d[there:landing], summary["lag_s"])
    said = [w for _, w in summary["vehicles"][0]["events"] if w.startswith("no progress")]
    assert not said, said


def test_a_drone_ignoring_its_targets_on_the_way_to_the_station_is_still_flagged(tmp_path: Path) -> None:
    r, emu, out, dropped = _fly(tmp_path, _one_drone_mission(tmp_path), ignore_trip=True)
    assert r.returncode == 0, r.stderr[-2000:]
    assert dropped > 0  # the vehicle really dropped the trip's targets
    dec = decisions(out)
    sent = next(d["t"] for d in dec for e in d.get("events", []) if e.get("reason") == "refill")
    flagged = _no_progress(out)
    assert flagged and flagged[0][0] > sent, (sent, flagged[:2])
    assert "mode GUIDED" in flagged[0][1]["detail"], flagged[0]
    for rec in dec:  # pump off and out of the coverage from the trip on
        if rec["t"] >= sent:
            assert rec["rates"][0] == 0.0 and not rec["in_coverage"][0], rec
    assert not any(e["kind"] == "land" for d in dec for e in d.get("events", []))  # never arrived
    assert not any("tank refilled" in e["text"] for e in emulator_events(emu))
