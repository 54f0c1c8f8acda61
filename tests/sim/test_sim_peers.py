"""Real third-party peers fly the emulator: MAVSDK 4.x (native binding) and MAVProxy (headless)."""

from __future__ import annotations

import math
import subprocess
import sys
from pathlib import Path

import pytest

from cropduster_sim.emulator import EmulatorConfig, EmulatorThread
from cropduster_sim.testing import wait_for

SPEEDUP = 10.0


@pytest.fixture
def emu():
    th = EmulatorThread(EmulatorConfig(vehicles=1, base_port=0, speedup=SPEEDUP))
    th.start()
    yield th
    th.stop()


def test_mavsdk_connects_reads_position_arms_and_takes_off(emu):
    from mavsdk import ComponentType, Configuration, Mavsdk
    from mavsdk.plugins.action import action
    from mavsdk.plugins.telemetry import telemetry

    port = emu.addresses[0][1]
    sdk = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
    try:
        assert sdk.add_any_connection(f"tcpout://127.0.0.1:{port}").name == "SUCCESS"
        system = sdk.first_autopilot(5.0)
        assert system is not None
        tel, act = telemetry.Telemetry(system), action.Action(system)
        tel.set_rate_position(5.0)
        tel.set_rate_health(2.0)
        wait_for(
            lambda: (
                tel.health().is_global_position_ok
                and tel.health().is_home_position_ok
                and tel.health().is_armable
            ),
            10,
            "MAVSDK health ok",
        )
        v = emu.vehicles[0]
        pos = tel.position()
        lat, lon, alt = v.geodetic()
        assert math.isclose(pos.latitude_deg, lat, abs_tol=1e-6)
        assert math.isclose(pos.longitude_deg, lon, abs_tol=1e-6)
        assert abs(pos.absolute_altitude_m - alt) < 0.1
        act.set_takeoff_altitude(8.0)
        act.arm()
        act.takeoff()  # MAVSDK switches to GUIDED and sends NAV_TAKEOFF for ArduPilot
        wait_for(lambda: tel.position().relative_altitude_m > 7.5, 10, "climb to 8 m")
        assert v.armed and v.mode == 4 and abs(v.alt - tel.position().relative_altitude_m) < 1.0
        assert tel.armed() and tel.in_air()
    finally:
        sdk.destroy()


def test_mavproxy_scripted_guided_takeoff(emu, tmp_path: Path):
    port = emu.addresses[0][1]
    v = emu.vehicles[0]
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "MAVProxy.mavproxy",
            f"--master=tcp:127.0.0.1:{port}",
            f"--state-basedir={tmp_path}",
            "--nowait",
            "--default-modules=link,mode,arm,cmdlong,param",
        ],
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        bufsize=1,
    )

    def say(cmd: str) -> None:
        proc.stdin.write(cmd + "\n")
        proc.stdin.flush()

    try:
        wait_for(lambda: v.ekf_ready and v.channels, 20, "EKF ready and MAVProxy connected")
        say("mode GUIDED")
        wait_for(lambda: v.mode == 4, 10, "GUIDED")
        say("arm throttle")
        wait_for(lambda: v.armed, 10, "armed")
        say("takeoff 10")
        wait_for(lambda: v.alt > 9.5, 15, "climb to 10 m")
        assert v.armed and v.mode == 4
    finally:
        proc.terminate()
        out = proc.communicate(timeout=10)[0]
    assert "NAV_TAKEOFF: ACCEPTED" in out, out[-2000:]


def test_mavsdk_mission_upload_download_and_auto(emu):
    from mavsdk import ComponentType, Configuration, Mavsdk
    from mavsdk.plugins.action import action
    from mavsdk.plugins.mission_raw import mission_raw as mr
    from mavsdk.plugins.telemetry import telemetry

    sdk = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
    try:
        sdk.add_any_connection(f"tcpout://127.0.0.1:{emu.addresses[0][1]}")
        system = sdk.first_autopilot(5.0)
        mission, act = mr.MissionRaw(system), action.Action(system)
        tel = telemetry.Telemetry(system)
        v = emu.vehicles[0]
        h = v.home
        lat, lon, _ = h.to_geodetic(10.0, 20.0, 0.0)  # 10 m east, 20 m north
        rel = 3  # MAV_FRAME_GLOBAL_RELATIVE_ALT
        items = [
            mr.MissionItem(
                0, 0, 16, 1, 1, 0, 0, 0, 0, round(h.lat_deg * 1e7), round(h.lon_deg * 1e7), h.alt_m, 0
            ),
            mr.MissionItem(1, rel, 22, 0, 1, 0, 0, 0, 0, 0, 0, 6.0, 0),
            mr.MissionItem(2, rel, 16, 0, 1, 0, 0, 0, 0, round(lat * 1e7), round(lon * 1e7), 6.0, 0),
            mr.MissionItem(3, rel, 21, 0, 1, 0, 0, 0, 0, 0, 0, 0.0, 0),  # NAV_LAND here
        ]
        mission.upload_mission(items)
        back = mission.download_mission()
        assert [(b.seq, b.command, b.x, b.y, b.z) for b in back[1:]] == [
            (i.seq, i.command, i.x, i.y, i.z) for i in items[1:]
        ]
        tel.set_rate_health(2.0)
        wait_for(
            lambda: tel.health().is_armable and tel.health().is_global_position_ok,
            10,
            "armable with a position estimate",
        )  # AUTO needs position (STABILIZE not)
        act.arm()
        mission.start_mission()  # AUTO
        wait_for(lambda: v.mode == 3 and not v.landed, 5, "AUTO takeoff")
        wait_for(lambda: not v.armed and v.landed, 30, "mission flown and landed")
        assert math.hypot(v.n - 20.0, v.e - 10.0) < 2.0  # landed at the waypoint
    finally:
        sdk.destroy()


def test_mavproxy_as_a_router_to_a_udp_ground_station(emu, tmp_path: Path):
    """emulator --tcp--> MAVProxy --udp--> pymavlink: telemetry out, commands back through it."""
    import socket

    from cropduster.link.codec import connect
    from cropduster.link.codec import mavlink as M

    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    udp_port = s.getsockname()[1]
    s.close()
    gcs = connect(f"udpin:127.0.0.1:{udp_port}", source_system=254)
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "MAVProxy.mavproxy",
            f"--master=tcp:127.0.0.1:{emu.addresses[0][1]}",
            f"--out=udpout:127.0.0.1:{udp_port}",
            f"--state-basedir={tmp_path}",
            "--daemon",
            "--nowait",
            "--default-modules=link",
        ],
        stdin=subprocess.DEVNULL,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    try:
        hb = gcs.recv_match(type="HEARTBEAT", blocking=True, timeout=15)
        assert hb is not None and hb.get_srcSystem() == 1 and hb.autopilot == 3
        v = emu.vehicles[0]
        ack = None
        for _ in range(20):  # the first frames open MAVProxy's route back; retry like a GCS
            gcs.mav.command_long_send(1, 0, M.MAV_CMD_DO_SET_SERVO, 0, 12, 1234, 0, 0, 0, 0, 0)
            ack = gcs.recv_match(type="COMMAND_ACK", blocking=True, timeout=0.5)
            if ack is not None:
                break
        assert ack is not None and ack.result == M.MAV_RESULT_ACCEPTED
        assert v.servo[12] == 1234
    finally:
        proc.terminate()
        proc.wait(timeout=10)
        gcs.close()
