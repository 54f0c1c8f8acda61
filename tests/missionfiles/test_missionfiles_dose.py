"""A dose per metre flown in AUTO on the emulator over real sockets: three vehicles, each prepared
with the pump guard (`cropduster prepare`), given the same 30 m spray leg (`upload`,
`start-mission`) and a GCS heartbeat, fly it at WPNAV_SPEED 4 m/s and 2 m/s with CDG_DOSE_SPD
3 m/s, and at 2 m/s with CDG_DOSE_SPD 0 (the dose over time, the control). Truth: each vehicle's
own SERVO_OUTPUT_RAW and GLOBAL_POSITION_INT on an independent connection (guard_helpers)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from cropduster.cli.main import main
from cropduster.config import load_mission
from cropduster.link.codec import mavlink as M
from cropduster.missionfiles.items import (
    FRAME_MISSION,
    FRAME_RELATIVE,
    DroneMission,
    FencePolygon,
    MissionItem,
)
from cropduster.missionfiles.qgc_plan import plan_document
from cropduster_sim.testing import Gcs, HeartbeatThread, wait_for
from tests.guard_helpers import Observer
from tests.onboard.test_onboard_flight import emulator
from tests.service_helpers import write_mission

SPEEDUP = 5.0
OFF, FULL, ON = 1000, 2000, 1300
DOSE_SPD = 3.0
LEG = ((0.0, 12.0), (0.0, 42.0))  # the spray leg from each vehicle's start (m east, north)
FLIGHTS = ((400.0, DOSE_SPD), (200.0, DOSE_SPD), (200.0, 0.0))  # (WPNAV_SPEED cm/s, CDG_DOSE_SPD)


def sortie(origin, start: tuple[float, float], dose_speed: float, field) -> DroneMission:
    """Pump off, take off to 4 m, fly to the leg's start, pump ON, its end, pump off, RTL."""
    where = [origin.to_geodetic(start[0] + dx, start[1] + dy, 0.0)[:2] for dx, dy in LEG]
    servo = lambda pwm: MissionItem(M.MAV_CMD_DO_SET_SERVO, FRAME_MISSION, (9.0, float(pwm), 0.0, 0.0))  # noqa: E731
    wp = lambda ll: MissionItem(M.MAV_CMD_NAV_WAYPOINT, FRAME_RELATIVE, (0.0, 0.0, 0.0, 0.0), *ll, 4.0)  # noqa: E731
    lat, lon, _ = origin.to_geodetic(*start, 0.0)
    items = [
        servo(OFF),
        MissionItem(M.MAV_CMD_NAV_TAKEOFF, FRAME_RELATIVE, (0.0, 0.0, 0.0, 0.0), lat, lon, 4.0),
        wp(where[0]),
        servo(ON),
        wp(where[1]),
        servo(OFF),
        MissionItem(M.MAV_CMD_NAV_RETURN_TO_LAUNCH, FRAME_MISSION),
    ]
    ring = tuple(
        origin.to_geodetic(float(x), float(y), 0.0)[:2]
        for x, y in field.buffer(3.0, join_style="mitre").exterior.coords[:-1]
    )
    return DroneMission(
        home=(lat, lon, origin.alt_m),
        items=items,
        fence=[FencePolygon(ring, True)],
        rally=[(lat, lon, 4.0)],
        dose_speed_m_s=dose_speed,
    )


def measured(obs: Observer, origin) -> tuple[float, float]:
    """(pump output x seconds, as a fraction of full; metres flown with the pump on)."""
    with obs.lock:
        pwm = np.array(obs.pwm, dtype=float)
        pos = np.array(
            [(t, *origin.to_enu(lat / 1e7, lon / 1e7, origin.alt_m)[:2]) for t, lat, lon, _ in obs.pos]
        )
    frac = np.clip((pwm[:-1, 1] - OFF) / (FULL - OFF), 0.0, 1.0)
    released = float(np.sum(frac * np.diff(pwm[:, 0])))
    on = np.interp(pos[:-1, 0], pwm[:, 0], pwm[:, 1]) > OFF
    steps = np.linalg.norm(np.diff(pos[:, 1:], axis=0), axis=1)
    return released, float(np.sum(steps[on]))


def test_a_slower_leg_releases_the_same_per_metre(tmp_path, capsys):
    mp = write_mission(tmp_path)
    m = load_mission(mp)
    origin = m.field.origin
    th = emulator(mp, tmp_path)
    beats, gcss, observers = [], [], []
    try:
        ports = [th.addresses[i][1] for i in range(len(FLIGHTS))]
        conns = [f"tcp:127.0.0.1:{p}" for p in ports]
        args = ["prepare", str(mp), "--speedup", str(SPEEDUP)]
        for c in conns:
            args += ["--vehicle", c]
        assert main(args) == 0, capsys.readouterr()
        for i, (port, (wpnav, dose)) in enumerate(zip(ports, FLIGHTS, strict=True)):
            beats.append(HeartbeatThread(port, period=0.5 / SPEEDUP).start())  # a GCS on the link
            g = Gcs(port, timeout=20)
            gcss.append(g)
            assert g.wait_heartbeat() is not None
            g.mav.param_set_send(i + 1, 1, b"WPNAV_SPEED", wpnav, M.MAV_PARAM_TYPE_REAL32)
            observers.append(Observer(port, sysid=i + 1))
            plan = tmp_path / f"drone-{i + 1}.plan"
            start = tuple(float(c) for c in m.vehicles.initial_m[i])
            plan.write_text(json.dumps(plan_document(sortie(origin, start, dose, m.field.polygon))))
            assert main(["upload", str(plan), "--vehicle", conns[i]]) == 0, capsys.readouterr()
            assert th.vehicles[i].params["CDG_DOSE_SPD"] == dose
            assert main(["start-mission", "--vehicle", conns[i], "--ready-timeout", "60"]) == 0
        for i, v in enumerate(th.vehicles[: len(FLIGHTS)]):
            wait_for(lambda v=v: th.call(lambda: not v.armed), 300, f"vehicle {i + 1} landed")
        got = [measured(o, origin) for o in observers]
    finally:
        for o in observers:
            o.close()
        for b in beats:
            b.stop()
        for g in gcss:
            g.close()
        th.stop()
    (_, fast_m), (_, slow_m), (_, timed_m) = got
    per_m = [r / d for r, d in got]
    planned = (ON - OFF) / (FULL - OFF) / DOSE_SPD  # s of full flow per metre
    print(
        f"per metre (s of full flow / m): 4 m/s {per_m[0]:.5f} over {fast_m:.1f} m, 2 m/s {per_m[1]:.5f} "
        f"over {slow_m:.1f} m, 2 m/s by time {per_m[2]:.5f} over {timed_m:.1f} m; planned {planned:.5f}"
    )
    for d in (fast_m, slow_m, timed_m):
        assert 28.0 < d < 34.0  # the pump on along the 30 m leg only
    assert per_m[1] == pytest.approx(per_m[0], rel=0.03)
    assert per_m[0] == pytest.approx(planned, rel=0.05) and per_m[1] == pytest.approx(planned, rel=0.05)
    assert per_m[2] > 1.5 * per_m[1]  # the same PWM by time: 2 m/s sprays more per metre
