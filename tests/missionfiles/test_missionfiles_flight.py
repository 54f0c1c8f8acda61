"""Planned missions on the emulator over real sockets (127.0.0.1, ephemeral ports): upload and
download equal, then all four demo drones fly their plans in AUTO over the emulator's world."""

from __future__ import annotations

import json
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np
import pytest
import shapely
from shapely.geometry import LineString

from cropduster.cli.main import main
from cropduster.config import load_mission
from cropduster.link.codec import mavlink as M
from cropduster.missionfiles import read_mission_file
from cropduster.missionfiles.upload import MissionLink, same_wire, wire_items
from cropduster_sim.emulator import EmulatorConfig, EmulatorThread
from cropduster_sim.testing import spray_drone  # the missions' autopilot configuration (pump 1000-2000 us)
from cropduster_sim.world import World, emulator_config_for

ROOT = Path(__file__).resolve().parents[2]
DEMO = ROOT / "missions" / "demo-field.toml"
SPEEDUP = 20.0


class MissionClockWorld(World):
    """The emulator's world with its clock starting at MISSION_START (`t0`, emulator seconds):
    a pre-planned mission's forecast begins when the mission does, so the truth is held at
    t = 0 while the test boots, uploads and arms."""

    t0: float | None = None

    def update(self, t_s: float) -> None:
        if self.t0 is not None:
            super().update(t_s - self.t0)


@pytest.fixture(scope="module")
def planned(demo_plan) -> Path:
    return demo_plan  # conftest: the demo field's CVT plan (.plan and .waypoints among its formats)


def test_upload_download_equal(planned: Path, tmp_path: Path, capsys) -> None:
    mission = load_mission(DEMO)
    cfg = emulator_config_for(
        mission, EmulatorConfig(base_port=0, speedup=SPEEDUP, boot_s=1.0, params=spray_drone())
    )
    with EmulatorThread(cfg) as th:
        ports = [p for _, p in th.addresses]
        for k, port in enumerate(ports[:2]):
            for suffix in (".plan", ".waypoints"):
                f = planned / f"drone-{k + 1}{suffix}"
                assert main(["upload", str(f), "--vehicle", f"tcp:127.0.0.1:{port}"]) == 0
                assert "verified" in capsys.readouterr().out
                m = read_mission_file(f)
                sent = wire_items(m)
                link = MissionLink(f"tcp:127.0.0.1:{port}")
                try:
                    back = link.download(M.MAV_MISSION_TYPE_MISSION)
                    fence = link.download(M.MAV_MISSION_TYPE_FENCE)
                finally:
                    link.close()
                assert len(back) == len(sent["mission"]) == len(m.items) + 1
                assert all(same_wire(a, b) for a, b in zip(sent["mission"][1:], back[1:], strict=True))
                if suffix == ".plan":  # the WPL has no fence: the .plan's stays on the vehicle
                    # the field (4 corners) and the farmstead and pond exclusions, vertex by vertex
                    assert len(fence) == len(sent["fence"]) == sum(len(z.vertices) for z in m.fence)
                    assert sum(z.inclusion for z in m.fence) == 1 and len(m.fence) == 3
                    assert all(same_wire(a, b) for a, b in zip(sent["fence"], fence, strict=True))
            # what the vehicle stores is what it flies: the emulator's own store agrees
            stored = th.call(lambda k=k: list(th.vehicles[k].store[0]))
            assert [it.command for it in stored[1:]] == [it.command for it in m.items]
        # a plan made for bare ArduCopter's 1100-1900 us pump range on this 1000-2000 us drone
        # would spray 10 % when it means off: refused before anything is sent, naming the item
        other = tmp_path / "other-range"
        assert (
            main(
                [
                    "plan",
                    str(DEMO),
                    "--out",
                    str(other),
                    "--format",
                    "plan",
                    "--set",
                    "run.t_end_s=120",
                    "--set",
                    "plan.pwm_off=1100",
                    "--set",
                    "plan.pwm_full=1900",
                    "--set",
                    "plan.pwm_step=40",
                ]
            )
            == 0
        )
        capsys.readouterr()
        assert main(["upload", str(other / "drone-1.plan"), "--vehicle", f"tcp:127.0.0.1:{ports[2]}"]) == 2
        err = capsys.readouterr().err.strip()
        assert "item 1 (DO_SET_SERVO 9) = 1100.0" in err and "SERVO9_MIN = 1000" in err, err
        assert th.call(lambda: len(th.vehicles[2].store.get(0, []))) <= 1  # nothing uploaded


def _spray_legs(plan_file: Path, mission) -> list[LineString]:
    """The plan's spray-on legs (local metres), read from the file."""
    m = read_mission_file(plan_file)
    o = mission.field.origin
    here = o.to_enu(*m.home[:2], o.alt_m)[:2]
    legs, on = [], False
    for it in m.items:
        if it.command == M.MAV_CMD_DO_SET_SERVO:
            on = it.params[1] > 1000
        elif it.command == M.MAV_CMD_NAV_WAYPOINT:
            nxt = o.to_enu(it.lat_deg, it.lon_deg, o.alt_m)[:2]
            if on and nxt != here:
                legs.append(LineString([here, nxt]))
            here = nxt
    return legs


def test_auto_flight_sprays_where_planned_and_pest_falls_as_predicted(planned: Path, tmp_path: Path) -> None:
    """All four drones fly their .plan in AUTO (upload, start-mission: GUIDED, arm, AUTO,
    MISSION_START). From the emulator's own spray log: every spray sample lies on (within 3 m:
    WPNAV_RADIUS 2 m at a corner + tolerance 0.5 m + one 0.2 s step at ~1 m/s) a planned
    spray-on leg of that drone, inside the field and clear of the no-spray zone; the pesticide
    released is the plan's within 5 % (measured -0.4 to +0.2 %, never above the 8.0 tank;
    SITL flew drone 1 at +2.6 %, drone 3 at +1.6 %); the world's pest at t_end is the predicted
    amount within 20 % (measured 3.303 vs 3.307: the plan is timed by ArduCopter's waypoint
    model, which the emulator's AUTO follows; it was +12 % when the plan assumed WPNAV_RADIUS
    early acceptance)."""
    mission = load_mission(DEMO)
    summary = json.loads((planned / "plan-summary.json").read_text())
    log = tmp_path / "log"
    cfg = emulator_config_for(
        mission, EmulatorConfig(base_port=0, speedup=SPEEDUP, boot_s=1.0, log_dir=log, params=spray_drone())
    )
    worlds: list[MissionClockWorld] = []

    def factory(emu):
        worlds.append(MissionClockWorld(mission, emu.vehicles, log_dir=log))
        return worlds[-1]

    t_end = float(mission.run.t_end_s)
    with EmulatorThread(cfg, factory) as th:
        conns = [f"tcp:127.0.0.1:{p}" for _, p in th.addresses]
        for k, conn in enumerate(conns):
            assert main(["upload", str(planned / f"drone-{k + 1}.plan"), "--vehicle", conn]) == 0
        th.call(lambda: setattr(worlds[0], "t0", th.emu.clock.now()))
        with ThreadPoolExecutor(4) as pool:
            codes = list(pool.map(lambda c: main(["start-mission", "--vehicle", c]), conns))
        assert codes == [0, 0, 0, 0]
        armed = th.call(lambda: [next(t for t, e in v.events if e.startswith("armed")) for v in th.vehicles])
        starts = [t - worlds[0].t0 for t in armed]
        assert max(starts) < 10.0, starts  # all four armed within 10 simulated s of the clock
        deadline = time.monotonic() + 3 * (t_end + 200) / SPEEDUP
        while th.call(lambda: any(v.armed for v in th.vehicles) or worlds[0].model.t * worlds[0].ts < t_end):
            assert time.monotonic() < deadline, "the missions did not finish"
            time.sleep(0.5)
        flown = th.call(lambda: worlds[0].amount_at(t_end))
        events = th.call(lambda: [list(v.events) for v in th.vehicles])
        texts = th.call(lambda: [s for v in th.vehicles for _, _, s in v.statustexts])
    assert not [s for s in texts if "refused" in s or "Channel" in s], texts
    rows = np.genfromtxt(log / "sprays.csv", delimiter=",", names=True)
    zones = shapely.union_all(list(mission.field.no_spray))
    radius = mission.vehicles.footprint_radius_m
    dt_model = mission.model.dt
    for k, d in enumerate(summary["drones"]):
        mine = rows[rows["sysid"] == k + 1]
        legs = shapely.union_all(_spray_legs(planned / f"drone-{k + 1}.plan", mission))
        pts = shapely.points(np.column_stack([mine["x_m"], mine["y_m"]]))
        dist = shapely.distance(legs, pts)
        assert len(mine) > 100 and float(np.max(dist)) < 3.0, (k, float(np.max(dist)))
        assert shapely.covers(mission.field.polygon, pts).all()
        assert float(shapely.distance(zones, pts).min()) > radius - 3.0  # the same 3 m
        released = float(np.sum(mine["rate_model"]) * dt_model)
        print(f"drone {k + 1}: released {released:.4g}, planned {d['pesticide']:.4g}")
        assert released == pytest.approx(d["pesticide"], rel=0.05), (k, released, d["pesticide"])
        assert released <= mission.vehicles.payload  # one tank (plan.tank unset: the payload)
    # each drone's flight, arming to disarmed after its RTL, is plan-summary's time within 5 %
    # (ArduCopter 4.7 SITL: drone 1 661.9 s against 655.0 s planned, drone 3 476.4 s against 470.0 s)
    for k, d in enumerate(summary["drones"]):
        armed_t = next(t for t, e in events[k] if e.startswith("armed"))
        done_t = next(t for t, e in events[k] if e.startswith("disarmed") and t > armed_t)
        assert done_t - armed_t == pytest.approx(d["flight_time_s"], rel=0.05), (k, done_t - armed_t)
    predicted = summary["predicted"]["amount_final"]
    assert flown == pytest.approx(predicted, rel=0.20), (flown, predicted)
    assert flown < 0.5 * summary["predicted"]["uncontrolled_amount_final"]
    print(
        f"flown final amount {flown:.4g}, predicted {predicted:.4g}, "
        f"uncontrolled {summary['predicted']['uncontrolled_amount_final']:.4g}"
    )


def test_the_emulator_flies_the_sortie_sitl_flew_as_sitl_did() -> None:
    """The drone-3 plan ArduCopter 4.7 SITL flew (tests/data/sitl-4.7-drone3-sortie.plan, planned
    with every DO_CHANGE_SPEED taken in full; docs/autopilot-notes.md#auto-waypoint-timing) on
    the emulator's drone 3, watched as SITL was (SERVO_OUTPUT_RAW at 10 Hz, MISSION_CURRENT):
    SITL ran 441.4 s from MISSION_START to disarmed and released 6.845 where the plan said
    469.3 s and 7.739; the emulator within 5 % of SITL (measured -2.3 %, -1.3 %), and its legs
    where a speed change met a leg under way as SITL's."""
    from tests.missionfiles.test_sitl_auto import Observer

    mission = load_mission(DEMO)
    plan = ROOT / "tests" / "data" / "sitl-4.7-drone3-sortie.plan"
    cfg = emulator_config_for(
        mission, EmulatorConfig(base_port=0, speedup=SPEEDUP, boot_s=1.0, params=spray_drone())
    )
    with EmulatorThread(cfg) as th:
        port = th.addresses[2][1]
        conn = f"tcp:127.0.0.1:{port}"
        assert main(["upload", str(plan), "--vehicle", conn]) == 0
        obs = Observer(port)
        obs.start()
        try:
            assert main(["start-mission", "--vehicle", conn]) == 0
            deadline = time.monotonic() + 3 * 600 / SPEEDUP
            while not (len(obs.armed) >= 2 and not obs.armed[-1][1]):
                assert time.monotonic() < deadline, "the sortie did not end"
                time.sleep(0.5)
        finally:
            obs.done.set()
            obs.join(5)
    armed_t, disarmed_t = obs.armed[0][0], obs.armed[-1][0]
    start_t = next(t for t, s in obs.current if t >= armed_t and s >= 1)  # MISSION_START
    pwm = np.array([p for p in obs.pwm if armed_t - 1 <= p[0] <= disarmed_t + 1], dtype=float)
    frac = np.clip(
        (pwm[:-1, 1] - mission.plan.pwm_off) / (mission.plan.pwm_full - mission.plan.pwm_off), 0, 1
    )
    released = (
        float(np.sum(frac * np.diff(pwm[:, 0])))
        * mission.vehicles.spray_max_rate
        / mission.field.time_scale_s
    )
    print(f"emulator: released {released:.4g} (SITL 6.845), {disarmed_t - start_t:.1f} s (SITL 441.4 s)")
    assert disarmed_t - start_t == pytest.approx(441.4, rel=0.05)
    assert released == pytest.approx(6.845, rel=0.05)
    # leg by leg where a speed change did or did not reach the leg under way (SITL's times
    # from the waypoint before, by MISSION_CURRENT at 2 Hz: +-0.5 s): 0.3 -> 0.6 m/s taken,
    # 6 -> 1.5, 0.7 -> 0.4, 0.9 -> 0.4 and 0.4 -> 0.2 kept
    for seq, before, sitl in ((8, 6, 7.2), (39, 37, 12.0), (49, 47, 4.5), (94, 92, 6.5), (96, 94, 7.8)):
        assert obs.reached[seq] - obs.reached[before] == pytest.approx(sitl, abs=1.0), seq
