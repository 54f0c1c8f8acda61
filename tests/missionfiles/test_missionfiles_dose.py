"""A dose per metre flown in AUTO on the emulator over real sockets: three vehicles, each prepared
with the pump guard (`cropduster prepare`), given the same 30 m spray leg (`upload`,
`start-mission`) and a GCS heartbeat, fly it at WPNAV_SPEED 4 m/s and 2 m/s with CDG_DOSE_SPD
3 m/s, and at 2 m/s with CDG_DOSE_SPD 0 (the dose over time, the control). Truth: each vehicle's
own SERVO_OUTPUT_RAW and GLOBAL_POSITION_INT on an independent connection (guard_helpers).
Then the demo plan's drone-1 sortie dosed per metre against its plan-summary."""

from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np
import pytest

from cropduster.cli.main import main
from cropduster.config import load_mission
from cropduster.errors import ConfigError
from cropduster.link.codec import mavlink as M
from cropduster.missionfiles import read_mission_file
from cropduster.missionfiles.items import (
    FRAME_MISSION,
    FRAME_RELATIVE,
    DroneMission,
    FencePolygon,
    MissionItem,
)
from cropduster.missionfiles.qgc_plan import plan_document
from cropduster_sim.emulator import EmulatorConfig, EmulatorThread
from cropduster_sim.testing import Gcs, HeartbeatThread, spray_drone, wait_for
from cropduster_sim.world import emulator_config_for
from tests.guard_helpers import Observer
from tests.onboard.test_onboard_flight import emulator
from tests.service_helpers import write_mission

DEMO = Path(__file__).resolve().parents[2] / "missions" / "demo-field.toml"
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


def measured(obs: Observer, origin) -> tuple[float, float, float]:
    """(pump output x seconds, as a fraction of full; metres flown with the pump on; the relative
    uncertainty of their ratio from the sampling). Telemetry samples a change somewhere between
    two reports, and a stalled emulator skips reports: each PWM change may be off by its change
    times the gap it fell in, and each on/off edge by the path flown in that gap (the path
    interpolated between position reports)."""
    with obs.lock:
        pwm = np.array(obs.pwm, dtype=float)
        pos = np.array(
            [(t, *origin.to_enu(lat / 1e7, lon / 1e7, origin.alt_m)[:2]) for t, lat, lon, _ in obs.pos]
        )
    t, frac = pwm[:, 0], np.clip((pwm[:, 1] - OFF) / (FULL - OFF), 0.0, 1.0)
    released = float(np.sum(frac[:-1] * np.diff(t)))
    released_err = float(np.sum(np.abs(np.diff(frac)) * np.diff(t)))
    steps = np.linalg.norm(np.diff(pos[:, 1:], axis=0), axis=1)
    path = np.interp(t, pos[:, 0], np.concatenate(([0.0], np.cumsum(steps))))  # metres flown
    flown, on = np.diff(path), pwm[:-1, 1] > OFF  # between PWM reports, and the pump then
    metres = float(np.sum(flown[on]))
    metres_err = float(np.sum(flown[np.diff(pwm[:, 1] > OFF)]))  # where the pump switched
    return released, metres, released_err / released + metres_err / metres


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
        # a sortie dosed by time uploaded next: the guard's reference speed back to 0
        plan = tmp_path / "by-time.plan"
        start = tuple(float(c) for c in m.vehicles.initial_m[0])
        plan.write_text(json.dumps(plan_document(sortie(origin, start, 0.0, m.field.polygon))))
        assert main(["upload", str(plan), "--vehicle", conns[0]]) == 0, capsys.readouterr()
        assert th.vehicles[0].params["CDG_DOSE_SPD"] == 0.0
    finally:
        for o in observers:
            o.close()
        for b in beats:
            b.stop()
        for g in gcss:
            g.close()
        th.stop()
    (_, fast_m, fast_u), (_, slow_m, slow_u), (_, timed_m, _) = got
    per_m = [r / d for r, d, _ in got]
    planned = (ON - OFF) / (FULL - OFF) / DOSE_SPD  # s of full flow per metre
    print(
        f"per metre (s of full flow / m): 4 m/s {per_m[0]:.5f} over {fast_m:.1f} m (+-{fast_u:.1%}), "
        f"2 m/s {per_m[1]:.5f} over {slow_m:.1f} m (+-{slow_u:.1%}), 2 m/s by time {per_m[2]:.5f} "
        f"over {timed_m:.1f} m; planned {planned:.5f}"
    )
    for d in (fast_m, slow_m, timed_m):
        assert 28.0 < d < 34.0  # the pump on along the 30 m leg only
    # 1 %: the guard's own agreement between the two speeds (0.4 % measured), plus the sampling's
    assert per_m[1] == pytest.approx(per_m[0], rel=0.01 + fast_u + slow_u)
    # 3 %: the acceleration and deceleration at the leg's ends (0.6-0.9 % measured), plus sampling
    assert per_m[0] == pytest.approx(planned, rel=0.03 + fast_u)
    assert per_m[1] == pytest.approx(planned, rel=0.03 + slow_u)
    assert per_m[2] > 1.5 * per_m[1]  # the same PWM by time: 2 m/s sprays more per metre


def test_the_emulator_flies_the_demo_sortie_dosed_per_metre_as_planned(
    metre_plan: Path, tmp_path: Path, capsys
) -> None:
    """Drone 1's sortie of the demo plan dosed per metre, on the emulator with the pump guard
    prepared and a GCS heartbeat: the release by its own SERVO_OUTPUT_RAW and the time from
    MISSION_START to disarmed are plan-summary's within 5 %, the release within the tank."""
    from tests.missionfiles.test_sitl_auto import Observer

    speedup = 20.0
    mission = load_mission(DEMO)
    summary = json.loads((metre_plan / "plan-summary.json").read_text())["drones"][0]
    plan = metre_plan / "drone-1.plan"
    assert read_mission_file(plan).dose_speed_m_s > 0
    cfg = emulator_config_for(
        mission,
        EmulatorConfig(base_port=0, speedup=speedup, boot_s=1.0, params=spray_drone(), workdir=tmp_path),
    )
    with EmulatorThread(cfg) as th:
        port = th.addresses[0][1]
        conn = f"tcp:127.0.0.1:{port}"
        assert main(["prepare", str(DEMO), "--vehicle", conn, "--speedup", f"{speedup:g}"]) == 0
        beats = HeartbeatThread(port, period=0.5 / speedup).start()
        obs = Observer(port)
        obs.start()
        try:
            assert main(["upload", str(plan), "--vehicle", conn]) == 0
            assert main(["start-mission", "--vehicle", conn]) == 0
            deadline = time.monotonic() + 3 * (summary["flight_time_s"] + 120) / speedup
            while not (len(obs.armed) >= 2 and not obs.armed[-1][1]):
                assert time.monotonic() < deadline, "the sortie did not end"
                time.sleep(0.5)
        finally:
            obs.done.set()
            obs.join(5)
            beats.stop()
        texts = th.call(lambda: [s for _, _, s in th.vehicles[0].statustexts])
    assert not [s for s in texts if s.startswith("Lua:") or "CDG error" in s], texts
    armed_t, disarmed_t = obs.armed[0][0], obs.armed[-1][0]
    start_t = next(t for t, s in obs.current if t >= armed_t and s >= 1)  # MISSION_START
    pwm = np.array([p for p in obs.pwm if armed_t - 1 <= p[0] <= disarmed_t + 1], dtype=float)
    frac = np.clip(
        (pwm[:-1, 1] - mission.plan.pwm_off) / (mission.plan.pwm_full - mission.plan.pwm_off), 0, 1
    )
    rate = float(mission.vehicles.spray_max_rate) / float(mission.field.time_scale_s)
    released = float(np.sum(frac * np.diff(pwm[:, 0])) * rate)
    flown_s = disarmed_t - start_t
    print(
        f"emulator x{speedup:g}, per metre: released {released:.4g} (plan {summary['pesticide']:.4g}), "
        f"MISSION_START to disarmed {flown_s:.1f} s (plan {summary['flight_time_s']:.1f} s)"
    )
    assert released == pytest.approx(summary["pesticide"], rel=0.05)
    assert released <= float(mission.vehicles.payload)
    assert flown_s == pytest.approx(summary["flight_time_s"], rel=0.05)


def test_a_dose_per_metre_needs_the_servo_pump_on_ardupilot() -> None:
    with pytest.raises(ConfigError, match="plan.dose"):
        load_mission(DEMO, ['plan.dose="metre"', 'plan.spray="sprayer"'])


def test_upload_refuses_a_plan_dosed_per_metre_on_a_vehicle_without_a_guard(metre_plan: Path, capsys) -> None:
    plan = metre_plan / "drone-1.plan"
    speed = json.loads(plan.read_text())["mission"]["params"]["CDG_DOSE_SPD"]
    assert read_mission_file(plan).dose_speed_m_s == speed > 0
    cfg = emulator_config_for(
        load_mission(DEMO), EmulatorConfig(base_port=0, speedup=SPEEDUP, boot_s=1.0, params=spray_drone())
    )
    with EmulatorThread(cfg) as th:  # no working folder: no scripting, no guard
        conn = f"tcp:127.0.0.1:{th.addresses[0][1]}"
        assert main(["upload", str(plan), "--vehicle", conn, "--timeout", "1"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "no pump guard" in err[0] and "cropduster prepare" in err[0], err
