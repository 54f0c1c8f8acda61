"""The waypoint model against its closed forms (a jerk-limited move from rest to rest) and
against ArduCopter 4.7 SITL's figures (docs/autopilot-notes.md#auto-waypoint-timing)."""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest

from cropduster.missionfiles.schedule import rtl_s
from cropduster.missionfiles.waypoint_model import ARDUCOPTER, WaypointModel

J, A = 1.0, 2.5  # WPNAV_JERK m/s^3, WPNAV_ACCEL m/s^2 (ArduCopter 4.7 defaults)


def test_a_long_leg_is_cruise_plus_one_ramp() -> None:
    # below A^2/J = 6.25 m/s the ramp is jerk-only: 2 sqrt(v/J), covering v * ramp / 2 each way
    for v in (0.5, 2.0, 6.0):
        ramp = 2 * math.sqrt(v / J)
        p = ARDUCOPTER.profile(100.0, v)
        assert p.duration_s == pytest.approx(100.0 / v + ramp, rel=1e-9)
        assert p.braking_s == pytest.approx(ramp, rel=1e-9)
        assert p.at(p.duration_s / 2) == pytest.approx((50.0, v), rel=1e-6)
    # above it the acceleration limit is reached: v/A + A/J
    p = ARDUCOPTER.profile(200.0, 10.0)
    assert p.braking_s == pytest.approx(10.0 / A + A / J, rel=1e-9)
    assert max(p.state(t)[2] for t in (0.5 * k for k in range(40))) == pytest.approx(A, rel=1e-6)


def test_a_short_leg_peaks_lower_and_the_profile_ends_at_rest_at_its_end() -> None:
    p = ARDUCOPTER.profile(1.0, 5.0)
    # peak v with v * 2 sqrt(v/J) = L: v = (L / 2)^(2/3) J^(1/3)
    assert p.peak_m_s == pytest.approx((1.0 / 2) ** (2 / 3), rel=1e-6)
    assert p.duration_s == pytest.approx(4 * math.sqrt(p.peak_m_s / J), rel=1e-6)
    s, v, a = p.state(p.duration_s - 1e-9)
    assert s == pytest.approx(1.0, abs=1e-6) and v == pytest.approx(0.0, abs=1e-4)
    assert abs(a) < 1e-3
    ts = [p.duration_s * k / 200 for k in range(201)]
    dist = [p.at(t)[0] for t in ts]
    assert all(b >= a - 1e-12 for a, b in zip(dist, dist[1:], strict=False))  # never back


def test_a_straight_on_waypoint_saves_a_whole_braking_a_sharp_fast_corner_less() -> None:
    m = ARDUCOPTER
    a, b = m.profile(20.0, 2.0), m.profile(20.0, 2.0)
    assert m.overlap_s(a, b, 0.0) == pytest.approx(a.braking_s)  # straight on: full overlap
    # at constant speed through collinear waypoints each leg takes L / v
    assert m.interval(20.0, 2.0, m.overlap_s(a, b, 0.0))[0] == pytest.approx(20.0 / 2.0)
    # a right angle at 6 m/s: the full overlap would cut it by sqrt(2) J (ramp/2)^3 / 6 =
    # 3.46 m, more than WPNAV_RADIUS 2 m, so the overlap is shortened to cut exactly 2 m
    a, b = m.profile(80.0, 6.0), m.profile(80.0, 6.0)
    half = a.braking_s / 2
    assert math.sqrt(2) * J * half**3 / 6 == pytest.approx(3.46, abs=0.01)
    ov = m.overlap_s(a, b, math.pi / 2)
    assert 0 < ov < a.braking_s
    short = a.length_m - a.at(a.duration_s - ov / 2)[0]
    assert math.sqrt(2) * short == pytest.approx(2.0, abs=1e-3)
    assert m.overlap_s(a, b, math.pi / 2, radius_m=0.0) == pytest.approx(0.0, abs=1e-6)


def test_the_model_predicts_sitl_on_the_recorded_sortie() -> None:
    # the demo sortie as SITL flew it with the WPNAV_RADIUS schedule (the recording's mission):
    # the model chains the 82 legs from the takeoff; SITL reached the last waypoint at 737.7 s
    # after MISSION_START (takeoff reached at 6.7 s) -- the model within 2 %
    rec = json.loads((Path(__file__).parents[1] / "data" / "arducopter-4.7-download.json").read_text())
    f = rec["fields"]
    rows = [dict(zip(f, r, strict=True)) for r in rec["mission"]["sent"]]
    m = WaypointModel(accel=A, jerk=J)
    lat0 = math.radians(rows[0]["x"] / 1e7)
    speed, prev_xy, prev, t = 6.0, None, None, 6.7
    for r in rows[1:]:
        if r["command"] == 178:
            speed = r["param2"]
        elif r["command"] in (16, 22):
            xy = (r["y"] / 1e7 * 111_320 * math.cos(lat0), r["x"] / 1e7 * 110_574)
            if prev_xy is not None and r["command"] == 16:
                vec = (xy[0] - prev_xy[0], xy[1] - prev_xy[1])
                length = math.hypot(*vec)
                hold = r["param1"]
                if length > 1e-3:
                    prof = m.profile(length, speed)
                    ov = 0.0
                    if prev is not None:
                        turn = abs(
                            math.remainder(
                                math.atan2(vec[1], vec[0]) - math.atan2(prev[1][1], prev[1][0]), math.tau
                            )
                        )
                        ov = m.overlap_s(prev[0], prof, turn)
                    t += m.interval(length, speed, ov)[0] + hold
                    prev = None if hold >= 1 else (prof, vec)
                else:
                    t += hold
            prev_xy = xy
    assert t == pytest.approx(737.7, rel=0.02)


def test_rtl_time_is_sitls() -> None:
    # SITL: from the last waypoint (4 m up, 117 m from the rally point) to disarmed in 56.0 s
    assert rtl_s(117.0, 4.0) == pytest.approx(56.0, rel=0.05)
