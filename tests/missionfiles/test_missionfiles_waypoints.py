"""The waypoint model against its closed forms (an S-curve move from rest to rest) and against
ArduCopter 4.7 SITL's figures (docs/autopilot-notes.md#auto-waypoint-timing): two recorded
sorties replayed leg by leg, and SCurve's rule for a speed change reaching a leg under way."""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest

from cropduster.link.codec import mavlink as M
from cropduster.missionfiles import read_mission_file
from cropduster.missionfiles.schedule import rtl_s
from cropduster.missionfiles.waypoint_model import ARDUCOPTER, Profile, WaypointModel

J, A, TJ = 1.0, 2.5, 0.3  # WPNAV_JERK m/s^3, WPNAV_ACCEL m/s^2, SCurve's jerk time 2 ATC_INPUT_TC
DATA = Path(__file__).parents[1] / "data"
PLAIN = WaypointModel(accel=A, jerk=J, jerk_time_s=0.0)  # a plain jerk-limited S-curve


def _ramp(v: float, tj: float) -> float:
    """SCurve::calculate_path's time from rest to v: raised-cosine jerk pulses of tj around J,
    below the acceleration limit while v <= A (tj + A / J)."""
    return tj + math.sqrt(tj * tj + 4 * v / J) if v <= A * (tj + A / J) else tj + A / J + v / A


@pytest.mark.parametrize("tj", [0.0, TJ])
def test_a_long_leg_is_cruise_plus_one_ramp(tj: float) -> None:
    m = WaypointModel(accel=A, jerk=J, jerk_time_s=tj)
    # with tj = 0 below A^2/J the ramp is 2 sqrt(v/J); each ramp covers v * ramp / 2
    for v in (0.5, 2.0, 6.0):
        ramp = _ramp(v, tj)
        p = m.profile(100.0, v)
        assert p.duration_s == pytest.approx(100.0 / v + ramp, rel=1e-9)
        assert p.braking_s == pytest.approx(ramp, rel=1e-9)
        assert p.at(p.duration_s / 2) == pytest.approx((50.0, v), rel=1e-6)
        assert p.at(ramp) == pytest.approx((v * ramp / 2, v), rel=1e-6)
    assert PLAIN.profile(100.0, 2.0).braking_s == pytest.approx(2 * math.sqrt(2.0 / J), rel=1e-9)
    # above it the acceleration limit is reached
    p = m.profile(200.0, 10.0)
    assert p.braking_s == pytest.approx(tj + 10.0 / A + A / J, rel=1e-9)
    assert max(p.state(t)[2] for t in (0.5 * k for k in range(40))) == pytest.approx(A, rel=1e-6)


@pytest.mark.parametrize("tj", [0.0, TJ])
def test_a_short_leg_peaks_lower_and_the_profile_ends_at_rest_at_its_end(tj: float) -> None:
    p = WaypointModel(accel=A, jerk=J, jerk_time_s=tj).profile(1.0, 5.0)
    # the peak v covers the leg in its two ramps: v * ramp(v) = L; with tj = 0, (L / 2)^(2/3)
    assert p.peak_m_s * _ramp(p.peak_m_s, tj) == pytest.approx(1.0, rel=1e-6)
    if tj == 0:
        assert p.peak_m_s == pytest.approx((1.0 / 2) ** (2 / 3), rel=1e-6)
    assert p.duration_s == pytest.approx(2 * _ramp(p.peak_m_s, tj), rel=1e-6)
    _ends_at_rest(p)


def _ends_at_rest(p: Profile) -> None:
    """At its length, at rest, never backwards."""
    s, v, a = p.state(p.duration_s - 1e-9)
    assert s == pytest.approx(p.length_m, abs=1e-6) and v == pytest.approx(0.0, abs=1e-4)
    assert abs(a) < 1e-3
    ts = [p.duration_s * k / 400 for k in range(401)]
    dist = [p.at(t)[0] for t in ts]
    assert all(b >= a - 1e-12 for a, b in zip(dist, dist[1:], strict=False))


def test_a_straight_on_waypoint_saves_a_whole_braking_a_sharp_fast_corner_less() -> None:
    for m in (PLAIN, ARDUCOPTER):
        a, b = m.profile(20.0, 2.0), m.profile(20.0, 2.0)
        assert m.overlap_s(a, b, 0.0) == pytest.approx(a.braking_s)  # straight on: full overlap
        # at constant speed through collinear waypoints each leg takes L / v
        assert m.interval(20.0, 2.0, m.overlap_s(a, b, 0.0))[0] == pytest.approx(20.0 / 2.0)
        a, b = m.profile(80.0, 6.0), m.profile(80.0, 6.0)
        ov = m.overlap_s(a, b, math.pi / 2)
        assert 0 < ov < a.braking_s
        short = a.length_m - a.at(a.duration_s - ov / 2)[0]
        assert math.sqrt(2) * short == pytest.approx(2.0, abs=1e-3)  # the corner cut at 2 m
        assert m.overlap_s(a, b, math.pi / 2, radius_m=0.0) == pytest.approx(0.0, abs=1e-6)
    # a right angle at 6 m/s: the full overlap would cut it by sqrt(2) J (ramp/2)^3 / 6 =
    # 3.46 m, more than WPNAV_RADIUS 2 m, so the overlap is shortened to cut exactly 2 m
    half = PLAIN.profile(80.0, 6.0).braking_s / 2
    assert math.sqrt(2) * J * half**3 / 6 == pytest.approx(3.46, abs=0.01)


def test_a_speed_change_reaches_a_leg_under_way_as_scurve_allows() -> None:
    m = ARDUCOPTER
    # SITL, the demo's drone-3 sortie (legs built at the speed in force, the change run when
    # the waypoint before was reached): kept, leg by leg, where 12 jerk times (3.6 s) exceed
    # the cruise -- 6 -> 1.5 m/s on 45.5 m (flown in 12.0 s), 0.9 -> 0.4 on 5.2 m, 1.1 -> 0.8
    # on 6.4 m, 0.7 -> 0.4 on 3.2 m -- and the 10 -> 3 m/s change on the two-waypoint
    # mission's 40 m leg (a 6.70 m/s peak)
    for length, old, new in (
        (45.5, 6.0, 1.5),
        (5.2, 0.9, 0.4),
        (6.4, 1.1, 0.8),
        (3.2, 0.7, 0.4),
        (40, 10, 3),
    ):
        p = m.profile(length, old)
        assert m.changed(p, new) == p, (length, old, new)
    assert m.profile(40.0, 10.0).peak_m_s == pytest.approx(6.70, rel=0.1)
    # taken: 0.3 -> 0.6 m/s on 3.9 m (an increase, up to cruise / 12 jerk times = 0.96 m/s)
    p = m.changed(m.profile(3.9, 0.3), 0.6)
    assert (p.first_m_s, p.peak_m_s) == (0.3, 0.6)
    assert p.duration_s < m.profile(3.9, 0.3).duration_s
    # a long leg takes a decrease after its acceleration: it cruises at the new speed, brakes
    # from it and still stops at its end
    p = m.changed(m.profile(100.0, 6.0), 1.5)
    assert (p.first_m_s, p.peak_m_s) == (6.0, 1.5)
    assert p.braking_s == pytest.approx(_ramp(1.5, TJ))
    up, change = _ramp(6.0, TJ), _ramp(4.5, TJ)
    assert p.at(up) == pytest.approx((6.0 * up / 2, 6.0), rel=1e-6)
    assert p.at(up + change)[1] == pytest.approx(1.5, rel=1e-6)
    cruise_m = 100.0 - 6.0 * up / 2 - 3.75 * change - 1.5 * p.braking_s / 2
    assert p.duration_s == pytest.approx(up + change + cruise_m / 1.5 + p.braking_s, rel=1e-9)
    _ends_at_rest(p)
    # without an overlap the next leg is not under way: it starts from rest at the new speed
    prev = m.profile(20.0, 6.0)
    assert m.flown(45.5, 1.5, prev, 0.0, 6.0, radius_m=0.0) == (m.profile(45.5, 1.5), 0.0)
    flown, ov = m.flown(45.5, 1.5, prev, 0.0, 6.0)
    assert ov > 0 and flown == m.profile(45.5, 6.0)


def _replay(rows: list[tuple[int, int, float, float, tuple[float, float]]], t0: float) -> dict[int, float]:
    """Reached time of each NAV item of a mission (seq, command, param1, param2, local x/y m)
    by the model from the takeoff's reached time ``t0``: each leg built at the speed in force
    as the leg before began, the DO_CHANGE_SPEED before it applied as AUTO does (`flown`), a
    waypoint reached half way through its overlap with the next leg."""
    speed, at_start, prev_xy, prev, t, out = 6.0, None, None, None, t0, {}
    for seq, command, p1, p2, xy in rows:
        if command == M.MAV_CMD_DO_CHANGE_SPEED:
            speed = p2
        elif command in (M.MAV_CMD_NAV_WAYPOINT, M.MAV_CMD_NAV_TAKEOFF):
            if prev_xy is not None and command == M.MAV_CMD_NAV_WAYPOINT:
                vec = (xy[0] - prev_xy[0], xy[1] - prev_xy[1])
                length = math.hypot(*vec)
                if length > 1e-3:
                    turn = math.pi
                    if prev is not None:
                        turn = abs(
                            math.remainder(
                                math.atan2(vec[1], vec[0]) - math.atan2(prev[1][1], prev[1][0]), math.tau
                            )
                        )
                    prof, ov = ARDUCOPTER.flown(length, speed, prev[0] if prev else None, turn, at_start)
                    for s in [s for s in out if prev is not None and s >= prev[2]]:
                        out[s] -= ov / 2  # reached half way through the overlap
                    t += prof.duration_s - ov + p1
                    prev = None if p1 >= 1 else (prof, vec, seq)
                else:
                    t += p1
                    prev = None if p1 >= 1 else prev
            at_start, prev_xy = speed, xy
            out[seq] = t
    return out


def _ap_ne(lat: float, lon: float, lat0: float) -> tuple[float, float]:
    """East, north (m) of a position as ArduPilot scales degE7 (0.011131884502145034 m)."""
    scale = 0.011131884502145034
    return round(lon * 1e7) * scale * math.cos(lat0), round(lat * 1e7) * scale


def test_the_model_predicts_sitl_on_the_recorded_sorties() -> None:
    # drone 1's sortie as SITL flew it with the WPNAV_RADIUS schedule (the recording's
    # mission): from the takeoff (reached at 6.7 s) SITL reached the last waypoint at 737.7 s
    rec = json.loads((DATA / "arducopter-4.7-download.json").read_text())
    f = rec["fields"]
    sent = [dict(zip(f, r, strict=True)) for r in rec["mission"]["sent"]]
    lat0 = math.radians(sent[0]["x"] / 1e7)
    rows = [
        (
            k,
            r["command"],
            r["param1"],
            r["param2"],
            (r["y"] / 1e7 * 111_320 * math.cos(lat0), r["x"] / 1e7 * 110_574),
        )
        for k, r in enumerate(sent)
    ][1:]
    t = _replay(rows, 6.7)
    assert max(t.values()) == pytest.approx(737.7, rel=0.02)  # the model: 727.9 s (-1.3 %)
    # drone 3's sortie of the demo plan (tests/data, planned with DO_CHANGE_SPEED taken in full),
    # flown on SITL at speedup 5 (24 Dec 2026): takeoff reached 7.3 s after MISSION_START, the
    # last waypoint at 388.5 s; the legs where the change did or did not reach the leg under
    # way, each from the waypoint before (MISSION_CURRENT at 2 Hz: +-0.5 s)
    m = read_mission_file(DATA / "sitl-4.7-drone3-sortie.plan")
    # positions as ArduPilot's Location computes them from degE7 (LOCATION_SCALING_FACTOR m per
    # 1e-7 degree): 92 -> 94 is 5.230 m there, whose cruise at 0.9 m/s (3.59 s) keeps the speed
    lat0 = math.radians(m.home[0])
    rows = [
        (k, it.command, it.params[0], it.params[1], _ap_ne(it.lat_deg, it.lon_deg, lat0))
        for k, it in enumerate(m.items, start=1)
    ]
    t = _replay(rows, 7.3)
    assert max(t.values()) == pytest.approx(388.5, rel=0.02)  # the model: 382.1 s (-1.6 %)
    for seq, before, sitl in ((8, 6, 7.2), (39, 37, 12.0), (49, 47, 4.5), (94, 92, 6.5), (96, 94, 7.8)):
        assert t[seq] - t[before] == pytest.approx(sitl, abs=1.0), seq


def test_rtl_time_is_sitls() -> None:
    # SITL: from the last waypoint (4 m up, 117 m from the rally point) to disarmed in 56.0 s
    assert rtl_s(117.0, 4.0) == pytest.approx(56.0, rel=0.05)
