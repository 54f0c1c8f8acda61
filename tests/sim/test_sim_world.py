"""The emulator's world: a drone spraying over the source lowers the truth; readings keep the schema."""

from __future__ import annotations

import socket
import threading
import time

import numpy as np
import pytest

from cropduster.config import load_mission
from cropduster.sensors import decode
from cropduster_sim.emulator import EmulatorConfig, EmulatorThread
from cropduster_sim.testing import Direct, Gcs, M, spray_drone, take_off
from cropduster_sim.world import emulator_config_for, world_factory

SPEEDUP = 20.0
T_CHECK = 60.0  # simulated seconds (boot 10 s, spool-up and climb, then ~40 s of spraying)


@pytest.fixture(scope="module")
def mission():
    return load_mission(
        "missions/demo-field.toml",
        overrides=(
            "vehicles.count=1",
            "vehicles.initial_m=[[150.0, 40.0]]",  # start on the hotspot
            "model.nx=30",
            "model.ny=22",
            "sensors.period_s=2.0",
        ),
    )


def fly(mission, spray: bool, tmp_path=None, sensors_out=None):
    cfg = emulator_config_for(
        mission,
        EmulatorConfig(  # the mission's spray drone, quick boot
            base_port=0, speedup=SPEEDUP, boot_s=10.0, params=spray_drone()
        ),
    )
    th = EmulatorThread(cfg, world_factory(mission, sensors_out=sensors_out, log_dir=tmp_path))
    th.start()
    g = Gcs(th.addresses[0][1])
    try:
        assert g.wait_heartbeat() is not None
        take_off(g, 4.0)
        if spray:
            assert g.command(M.MAV_CMD_DO_SET_SERVO, 9, 2000) == M.MAV_RESULT_ACCEPTED
        world = th.emu.world
        while world.model.t * world.ts < T_CHECK + 1.0:
            g.recv(None, timeout=0.05)
        return world
    finally:
        g.close()
        th.stop()


@pytest.fixture(scope="module")
def unsprayed(mission):
    """One flight without spraying, its readings to a UDP listener: the control run of the spray
    test and the readings test's flight (readings sent out do not touch the truth). Returns the
    world and the datagrams received."""
    rx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    rx.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 22)
    rx.bind(("127.0.0.1", 0))
    rx.settimeout(0.5)
    raw = []
    stop = threading.Event()

    def listen() -> None:  # read while the emulator runs (a socket buffer holds ~300 datagrams)
        while not stop.is_set():
            try:
                raw.append(rx.recv(65536))
            except TimeoutError:
                continue

    th = threading.Thread(target=listen)
    th.start()
    try:
        world = fly(mission, False, sensors_out=rx.getsockname())
        time.sleep(0.3)
    finally:
        stop.set()
        th.join()
        rx.close()
    return world, raw


def test_spraying_over_the_source_lowers_the_truth(mission, unsprayed, tmp_path):
    sprayed = fly(mission, True, tmp_path)
    control = unsprayed[0]
    a, b = sprayed.amount_at(T_CHECK), control.amount_at(T_CHECK)
    removed = sprayed.stats.removed[1]
    assert removed > 0 and control.stats.removed == {}
    assert a < b - 0.2 * removed, (a, b, removed)
    # the same truth before any spraying: both runs agree at t = 2 s (before takeoff finished)
    assert sprayed.amount_at(2.0) == pytest.approx(control.amount_at(2.0), rel=1e-9)
    # logs: sprays at the drone's position (on the hotspot), truth snapshots, readings
    rows = (tmp_path / "sprays.csv").read_text().splitlines()
    assert rows[0].startswith("t_s,sysid,x_m,y_m")
    x, y = (float(v) for v in rows[-1].split(",")[2:4])
    assert abs(x - 150.0) < 1.0 and abs(y - 40.0) < 1.0
    truth = np.load(tmp_path / "truth.npz")
    assert truth["values"].shape[1:] == (23, 31)
    assert (tmp_path / "readings.jsonl").stat().st_size > 0


def test_readings_arrive_as_json_datagrams(mission, unsprayed):
    world, raw = unsprayed
    got = [decode(d) for d in raw]
    n = len(mission.sensors.positions_m)
    ground = [r for r in got if isinstance(r.sensor, int)]
    assert {r.sensor for r in ground} == set(range(n))
    # each ground reading carries its sensor's mission position; one per period per sensor
    pos = mission.sensors.positions_m
    for r in ground[: n * 3]:
        assert (r.x_m, r.y_m) == pytest.approx(tuple(pos[r.sensor]))
    times = sorted({r.t for r in ground if r.sensor == 0})
    assert np.median(np.diff(times)) == pytest.approx(2.0, abs=0.1)
    # the collocated drone sensor reports from the drone's position (the hotspot)
    drone = [r for r in got if r.sensor == "drone-1"]
    assert drone and abs(drone[-1].x_m - 150.0) < 1.0 and abs(drone[-1].y_m - 40.0) < 1.0
    assert 0.5 * world.stats.sent < len(got) <= world.stats.sent  # UDP may lose, never invent


def test_readings_are_stamped_with_the_truths_time_when_it_lags(mission, tmp_path):
    from cropduster_sim.emulator import DEFAULT_HOME
    from cropduster_sim.vehicle import Vehicle, VehicleConfig
    from cropduster_sim.world import World

    w = World(mission, [Vehicle(VehicleConfig(1, DEFAULT_HOME))], log_dir=tmp_path)
    try:
        w.MAX_STEPS_PER_UPDATE = 3  # the truth cannot keep up with a 30 s jump
        w.update(0.0)
        w.update(30.0)
        t_truth = w.model.t * w.ts
        assert t_truth < 30.0
        t_read, frames = w.readings[-1]
        assert t_read == pytest.approx(t_truth) and decode(frames[0]).t == pytest.approx(t_truth)
        w.update(31.0)
    finally:
        w.close()
    truth = np.load(tmp_path / "truth.npz")  # snapshots streamed to disk, then packed
    assert truth["values"].shape == (len(truth["t_s"]), 23, 31) and len(truth["t_s"]) >= 1
    assert not (tmp_path / "truth.f64.partial").exists()


def test_the_world_takes_the_pump_from_vehicles_pump_servo_whatever_its_function():
    from cropduster_sim.world import World

    m = load_mission(
        "missions/demo-field.toml",
        overrides=(
            "vehicles.count=1",
            "vehicles.initial_m=[[150.0, 40.0]]",
            "model.nx=12",
            "model.ny=9",
            "vehicles.pump_servo=11",
        ),
    )
    d = Direct(params=spray_drone())  # output 9 is the sprayer's pump; 11 has no function
    world = World(m, [d.v])
    assert d.v.pump_servo == 11
    d.fly(4.0)
    assert d.command(M.MAV_CMD_DO_SET_SERVO, 9, 2000) == M.MAV_RESULT_ACCEPTED
    d.run(0.5)
    assert d.v.spray_fraction == 0  # output 9 is not this mission's pump
    assert d.command(M.MAV_CMD_DO_SET_SERVO, 11, 1500) == M.MAV_RESULT_ACCEPTED
    d.run(0.5)
    assert d.v.spray_fraction == pytest.approx(0.5)  # (1500 - 1000) / (2000 - 1000)
    world.update(d.v.t)
    assert world.stats.removed.get(1, 0.0) > 0
    world.close()
