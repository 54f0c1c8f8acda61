"""Mission and fence protocol round trips, and an AUTO flight, over real sockets."""

from __future__ import annotations

import math

import pytest

from cropduster_sim.testing import (
    M,
    Repeater,
    download,
    emulator_and_gcs,
    item,
    ready_gcs,
    spray_drone,
    take_off,
    upload,
)

SPEEDUP = 20.0

FIELDS = ("seq", "frame", "command", "param1", "param2", "param3", "param4", "x", "y", "z")


@pytest.fixture
def gcs():
    with emulator_and_gcs(SPEEDUP, boot_s=10.0, params=spray_drone()) as pair:
        yield pair


def plan(v) -> list:
    """Home, takeoff, waypoint A, sprayer on, slow down, waypoint B, servo, RTL."""
    a = v.home.to_geodetic(20.0, 30.0, 0.0)  # 20 m east, 30 m north
    b = v.home.to_geodetic(-20.0, 30.0, 0.0)
    h = v.home
    return [
        item(0, M.MAV_CMD_NAV_WAYPOINT, h.lat_deg, h.lon_deg, h.alt_m, frame=M.MAV_FRAME_GLOBAL),
        item(1, M.MAV_CMD_NAV_TAKEOFF, alt=8.0),
        item(2, M.MAV_CMD_NAV_WAYPOINT, a[0], a[1], 8.0),
        item(3, M.MAV_CMD_DO_SPRAYER, p1=1, frame=M.MAV_FRAME_MISSION),
        item(4, M.MAV_CMD_DO_CHANGE_SPEED, p1=1, p2=3.0, p3=-1, frame=M.MAV_FRAME_MISSION),
        item(5, M.MAV_CMD_NAV_WAYPOINT, b[0], b[1], 6.0, p1=2.0),  # hold 2 s
        item(6, M.MAV_CMD_DO_SET_SERVO, p1=11, p2=1600, frame=M.MAV_FRAME_MISSION),
        item(7, M.MAV_CMD_NAV_RETURN_TO_LAUNCH, frame=M.MAV_FRAME_MISSION),
    ]


def fence_items(v, half: float) -> list:
    corners = [(-half, -half), (half, -half), (half, half), (-half, half)]
    out = []
    for i, (e, n) in enumerate(corners):
        lat, lon, _ = v.home.to_geodetic(e, n, 0.0)
        out.append(
            item(
                i,
                M.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION,
                lat,
                lon,
                0.0,
                p1=len(corners),
                frame=M.MAV_FRAME_GLOBAL,
                mission_type=1,
            )
        )
    return out


def polyline_distance(p, pts) -> float:
    """Distance from point p to the polyline through pts."""
    best = math.inf
    for (ax, ay), (bx, by) in zip(pts, pts[1:], strict=False):
        dx, dy = bx - ax, by - ay
        L2 = dx * dx + dy * dy
        u = 0.0 if L2 == 0 else max(0.0, min(1.0, ((p[0] - ax) * dx + (p[1] - ay) * dy) / L2))
        best = min(best, math.hypot(ax + u * dx - p[0], ay + u * dy - p[1]))
    return best


def same(a, b, skip: tuple[str, ...] = ()) -> bool:
    return all(getattr(a, f) == pytest.approx(getattr(b, f)) for f in FIELDS if f not in skip)


def test_mission_and_fence_round_trip_and_clear(gcs):
    th, g = gcs
    v = th.vehicles[0]
    items = plan(v)
    assert upload(g, items) == M.MAV_MISSION_ACCEPTED
    back = download(g)
    assert back is not None and len(back) == len(items)
    # as ArduCopter 4.7 SITL keeps them (tests/data/arducopter-4.7-download.json): the DO items
    # and RTL, sent with frame 2, come back with frame 0; everything else as sent
    located = {M.MAV_CMD_NAV_WAYPOINT, M.MAV_CMD_NAV_TAKEOFF}
    assert [b.frame for b in back[1:]] == [a.frame if a.command in located else 0 for a in items[1:]]
    assert all(
        same(a, b, skip=() if a.command in located else ("frame",))
        for a, b in zip(items[1:], back[1:], strict=True)
    )
    assert back[0].x == round(v.home.lat_deg * 1e7)  # item 0 is home
    fence = fence_items(v, 40.0)
    assert upload(g, fence, mission_type=1) == M.MAV_MISSION_ACCEPTED
    fback = download(g, mission_type=1)
    assert all(same(a, b) and b.mission_type == 1 for a, b in zip(fence, fback, strict=True))
    assert [b.autocontinue for b in fback] == [0] * len(fence)  # SITL: fence items come back 0
    assert len(download(g)) == len(items)  # the fence did not touch the mission
    # legacy float download (MISSION_REQUEST) agrees with the INT one
    g.mav.mission_request_send(1, 0, 2, 0)
    f = g.recv("MISSION_ITEM", cond=lambda m: m.seq == 2)
    assert f.x == pytest.approx(back[2].x / 1e7) and f.y == pytest.approx(back[2].y / 1e7)
    # clear the fence only
    g.mav.mission_clear_all_send(1, 0, 1)
    ack = g.recv("MISSION_ACK")
    assert ack.type == M.MAV_MISSION_ACCEPTED and ack.mission_type == 1
    assert download(g, mission_type=1) == []
    assert len(download(g)) == len(items)
    # an item out of sequence during an upload is refused, the upload still completes
    g.mav.mission_count_send(1, 0, 2, 0)
    assert g.recv("MISSION_REQUEST_INT").seq == 0
    bad = item(1, M.MAV_CMD_NAV_WAYPOINT)
    g.mav.send(bad)
    assert g.recv("MISSION_ACK").type == M.MAV_MISSION_INVALID_SEQUENCE
    assert upload(g, items[:2]) == M.MAV_MISSION_ACCEPTED
    assert len(download(g)) == 2
    # a NaN param ("unchanged", QGC's null) comes back 0, params as float32 (SITL: the demo
    # plan's NAV items' param4, DO_CHANGE_SPEED 0.2 -> 0.20000000298)
    nan = item(1, M.MAV_CMD_NAV_WAYPOINT, items[2].x / 1e7, items[2].y / 1e7, 8.0)
    nan.param4, nan.param2 = math.nan, 0.2
    assert upload(g, [items[0], nan]) == M.MAV_MISSION_ACCEPTED
    back = download(g)
    assert back[1].param4 == 0.0 and back[1].param2 == 0.20000000298023224
    assert upload(g, items[:2]) == M.MAV_MISSION_ACCEPTED
    # a global item with a latitude beyond 90 deg: NAKed as AP_Mission does, nothing stored
    far = [items[0], item(1, M.MAV_CMD_NAV_WAYPOINT, 95.0, 10.0, 10.0)]
    assert upload(g, far) == M.MAV_MISSION_INVALID_PARAM5_X
    assert len(download(g)) == 2


def test_auto_flight(gcs):
    th, g = gcs
    v = th.vehicles[0]
    items = plan(v)
    assert upload(g, items) == M.MAV_MISSION_ACCEPTED
    ready_gcs(g)
    g.request(M.MAVLINK_MSG_ID_MISSION_CURRENT, 2)
    assert g.set_mode(4) == 0
    assert g.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == 0
    assert g.set_mode(3) == M.MAV_RESULT_ACCEPTED  # AUTO on the ground waits ...
    assert g.wait("MISSION_CURRENT", lambda m: m.mission_state == M.MISSION_STATE_NOT_STARTED)
    assert th.call(lambda: v.landed and not v.auto_running)
    assert g.command(M.MAV_CMD_MISSION_START) == 0  # ... for MISSION_START: the takeoff item
    reached: list[int] = []
    track: list[tuple[float, float, float, float]] = []
    servo11 = spray = 0
    while True:
        m = g.recv(
            ["MISSION_ITEM_REACHED", "LOCAL_POSITION_NED", "HEARTBEAT", "SERVO_OUTPUT_RAW"], timeout=10
        )
        assert m is not None, f"mission stalled after {reached}"
        kind = m.get_type()
        if kind == "MISSION_ITEM_REACHED" and m.seq not in reached:
            reached.append(m.seq)
        elif kind == "LOCAL_POSITION_NED":
            track.append((m.x, m.y, m.z, math.hypot(m.vx, m.vy)))
        elif kind == "SERVO_OUTPUT_RAW":
            servo11 = max(servo11, m.servo11_raw)
            spray = max(spray, m.servo9_raw)
        elif kind == "HEARTBEAT" and reached and not m.base_mode & 128:
            break
    assert reached == [1, 2, 3, 4, 5, 6, 7]
    # ArduCopter 4.7 SITL flew this mission (docs/autopilot-notes.md#auto-waypoint-timing): A,
    # a 124 degree corner, reached 1.54 m from it (the S-curves of both legs added, the corner
    # kept within WPNAV_RADIUS), B (a hold, so a stop) 0.22 m from it; the emulator within 20 %
    # (or 0.1 m), and the track passes within WPNAV_RADIUS of both
    for seq, pt, sitl in ((2, (30.0, 20.0), 1.54), (5, (30.0, -20.0), 0.22)):
        assert polyline_distance(pt, [(x, y) for x, y, _, _ in track]) < 2.0
        at = [e for _, e in v.events if e.startswith(f"reached {seq} at")][0]
        n, e, _ = (float(c) for c in at.split(" at ")[1].split(","))
        assert math.hypot(n - pt[0], e - pt[1]) == pytest.approx(sitl, rel=0.2, abs=0.1)
    # climbed to 8 m first; A->B keeps the speed it was started with: the DO_CHANGE_SPEED
    # (3 m/s) runs when A is reached, after that leg's S-curve began (SITL: 6.70 m/s peak
    # between A and B at WPNAV_SPEED 10 m/s, the speed change unused)
    assert min(z for _, _, z, _ in track) == pytest.approx(-15.0, abs=0.3)  # RTL_ALT 15 m
    leg = [s for x, y, _, s in track if x > 28 and -18 < y < 18]
    assert leg and max(leg) == pytest.approx(6.70, rel=0.2)
    # leg timings (S-curves at WPNAV_ACCEL 2.5 m/s^2, WPNAV_JERK 1 m/s^3): SITL reached the
    # takeoff, A and B 9.1, 18.5 and 30.0 s after arming, and disarmed at 79.0 s (RTL home)
    events = list(v.events)
    armed = next(t for t, e in events if e.startswith("armed"))
    for seq, sitl in ((1, 9.1), (2, 18.5), (5, 30.0)):
        t = next(t for t, e in events if e.startswith(f"reached {seq} at"))
        assert t - armed == pytest.approx(sitl, rel=0.2), seq
    assert spray > 1000 and servo11 == 1600
    # where it stands disarmed: the first position reported after the disarm (an emulator that
    # stalled may have touched down and disarmed between two reports)
    m = g.recv(["LOCAL_POSITION_NED"], timeout=10)
    assert m is not None
    assert math.hypot(m.x, m.y) < 1.5 and abs(m.z) < 0.05  # landed at home
    assert v.spray_fraction == 0  # disarmed: AC_Sprayer stops (RTL itself does not)


def test_fence_ignores_a_target_outside_and_stops_a_velocity_short_of_it(gcs):
    # ArduCopter 4.7 SITL: a GUIDED target outside an enabled fence is dropped without a word
    # (the copter does not move); a velocity into it stops FENCE_MARGIN (2 m) inside, no breach
    th, g = gcs
    v = th.vehicles[0]
    assert upload(g, fence_items(v, 25.0), mission_type=1) == M.MAV_MISSION_ACCEPTED
    g.mav.param_set_send(1, 0, b"FENCE_ENABLE", 1, M.MAV_PARAM_TYPE_INT8)
    assert g.recv("PARAM_VALUE", cond=lambda m: m.param_id == "FENCE_ENABLE").param_value == 1
    take_off(g, 10.0)
    g.goto_local(60.0, 0.0, -10.0)
    up = th.call(lambda: v.t - v.t_boot)
    lp = g.wait("LOCAL_POSITION_NED", lambda m: m.time_boot_ms / 1e3 > up + 5.0)
    assert abs(lp.x) < 0.5 and th.call(lambda: v.mode) == 4
    assert th.call(lambda: v.stats.ignored["setpoint_outside_fence"]) == 1
    with Repeater(
        th.addresses[0][1],
        lambda mav: mav.set_position_target_local_ned_send(
            0, 1, 0, M.MAV_FRAME_LOCAL_NED, 0b110111000111, 0, 0, 0, 4.0, 0, 0, 0, 0, 0, 0, 0
        ),
        period=0.05,
    ):
        up = th.call(lambda: v.t - v.t_boot)
        lp = g.wait("LOCAL_POSITION_NED", lambda m: m.time_boot_ms / 1e3 > up + 15.0, timeout=30)
    assert 22.0 < lp.x < 24.0  # 25 - FENCE_MARGIN (SITL: 58.2 m on a 60 m circle)
    assert th.call(lambda: (v.mode, v.fence_breached)) == (4, False)
    assert not any("Fence" in s for _t, _sv, s in v.statustexts)


def test_auto_rtl_lands_at_the_nearest_rally_point(gcs):
    # ArduCopter's RTL goes to the nearest rally point, or home when that is nearer
    # (RALLY_INCL_HOME 1); on SITL the demo sortie's RTL landed 0.02 m from its rally point
    th, g = gcs
    v = th.vehicles[0]
    h = v.home
    far = v.home.to_geodetic(0.0, 30.0, 0.0)  # 30 m north
    rally = v.home.to_geodetic(10.0, 40.0, 0.0)  # 14 m from there, 41 m from home
    items = [
        item(0, M.MAV_CMD_NAV_WAYPOINT, h.lat_deg, h.lon_deg, h.alt_m, frame=M.MAV_FRAME_GLOBAL),
        item(1, M.MAV_CMD_NAV_TAKEOFF, alt=6.0),
        item(2, M.MAV_CMD_NAV_WAYPOINT, far[0], far[1], 6.0),
        item(3, M.MAV_CMD_NAV_RETURN_TO_LAUNCH, frame=M.MAV_FRAME_MISSION),
    ]
    assert upload(g, items) == M.MAV_MISSION_ACCEPTED
    assert (
        upload(
            g, [item(0, M.MAV_CMD_NAV_RALLY_POINT, rally[0], rally[1], 6.0, mission_type=2)], mission_type=2
        )
        == M.MAV_MISSION_ACCEPTED
    )
    ready_gcs(g)
    assert g.set_mode(4) == 0 and g.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == 0
    assert g.set_mode(3) == 0 and g.command(M.MAV_CMD_MISSION_START) == 0
    assert g.wait("HEARTBEAT", lambda m: m.base_mode & 128, timeout=10)
    assert g.wait("HEARTBEAT", lambda m: not m.base_mode & 128, timeout=60)
    n, e = th.call(lambda: (v.body.n, v.body.e))
    assert math.hypot(n - 40.0, e - 10.0) < 1.0, (n, e)  # landed at the rally point, not home
