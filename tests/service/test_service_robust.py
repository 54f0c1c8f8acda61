"""The planner service under trouble, over real sockets on 127.0.0.1: a stalled planner (its
backlog of readings keeps each reading's own arrival), signals during connect, bad spellings
refused before connecting, the GCS system id, a forced autopilot the vehicle contradicts, a
vehicle that ignores its targets (the progress watchdog), and a --speedup the vehicles do not run at."""

from __future__ import annotations

import asyncio
import json
import signal
import socket
import subprocess
import sys
import threading
import time

import numpy as np
import pytest

from cropduster.cli.main import main
from cropduster.config import load_mission
from cropduster.errors import LinkError
from cropduster.sensors import Reading, encode
from cropduster.sensors.ingest import SensorSpec, open_sensors
from cropduster.service.clocks import MissionClock
from cropduster.service.lifecycle import Service
from cropduster.service.options import ServiceConfig
from cropduster.service.rundir import READING_COLUMNS
from cropduster_sim.emulator import EmulatorConfig, EmulatorThread
from cropduster_sim.testing import Gcs, spray_drone
from cropduster_sim.world import emulator_config_for, world_factory
from tests.link_helpers import emulator_tlog
from tests.service_helpers import (
    BOOT_S,
    FakeLink,
    decisions,
    fly_command,
    free_udp_port,
    pumping_service,
    readings_rows,
    run_planner,
    start_planner,
    tracks,
    wait_line,
    write_mission,
)

SPEEDUP = 25.0


class _Sensors:
    """A sensor network (a thread): every sensor of the mesh sends one UDP reading per sensor
    period of mission time (sensor clock = mission clock + 1000 s) until ``until_s``."""

    def __init__(self, port: int, positions, period_s: float, clock: MissionClock, until_s: float) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.port, self.positions, self.period, self.clock = port, positions, period_s, clock
        self.until = until_s
        self.sent = 0
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()

    def _run(self) -> None:
        k = 0
        while (t := k * self.period) <= self.until:
            time.sleep(max(0.0, self.clock.t0 + t / self.clock.speedup - time.monotonic()))
            for i, (x, y) in enumerate(self.positions):
                self.sock.sendto(
                    encode(Reading(i, 1000.0 + t, float(x), float(y), 0.5)), ("127.0.0.1", self.port)
                )
                self.sent += 1
            k += 1
        self.sock.close()


def test_a_stalled_planner_keeps_each_readings_arrival_none_stale_all_reach_the_estimator(tmp_path):
    mission = load_mission(write_mission(tmp_path, t_end=50.0))
    positions = [tuple(p) for p in mission.sensors.positions_m]
    port = free_udp_port()
    fed: list[int] = []

    async def main() -> tuple[Service, _Sensors]:
        svc = Service(
            ServiceConfig(
                mission=mission,
                vehicles=("a", "b", "c", "d"),
                out=tmp_path / "run",
                speedup=SPEEDUP,
                figures=False,
            ),
            links=[FakeLink(k + 1) for k in range(4)],
        )
        await svc.connect()
        step = svc.ctrl.step

        def slow_step(t_s, obs):  # one stall of 2 wall s = 50 mission s (max_age_s is 20 s)
            fed.append(len(obs.readings))
            if abs(t_s - 6.0) < 1e-9:
                time.sleep(2.0)
            return step(t_s, obs)

        svc.ctrl.step = slow_step
        svc.clock = MissionClock(SPEEDUP)
        close = await open_sensors(SensorSpec("udp", "127.0.0.1", port), svc.queue)
        net = _Sensors(port, positions, float(mission.sensors.period_s), svc.clock, until_s=40.0)
        try:
            await svc.run_loop()
        finally:
            await close()
            net.thread.join(5)
            await svc.finish()
            svc.run.summary(svc.summary())
            svc.run.close()
        return svc, net

    svc, net = asyncio.run(main())
    assert max(svc.lags) > 20.0  # the stall happened: a tick 20+ mission s late
    rows = readings_rows(tmp_path / "run")
    assert net.sent == 21 * len(positions)
    assert len(rows) == net.sent
    reasons = {r["reason"] for r in rows if r["status"] == "rejected"}
    assert reasons == set(), reasons  # none stale, none anything else
    assert sum(fed) + svc.feed.held == net.sent  # all reach the estimator (or wait for it)
    assert sum(fed) >= 19 * len(positions)
    s = json.loads((tmp_path / "run" / "summary.json").read_text())
    assert s["readings_missed"] == 0 and s["readings"] == {"accepted": net.sent}
    # each reading's receive time is its own arrival: seconds after it was taken on a loaded
    # machine at 25x, never the 40 mission s of the backlog drained after the stall
    late = [float(r["t_received_s"]) - (float(r["t"]) - 1000.0) for r in rows]
    assert max(late) < 10.0, max(late)


def _fly(*args: str, timeout: float = 60.0) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "cropduster", "fly", *args], capture_output=True, text=True, timeout=timeout
    )


def _silent_vehicles(n: int = 4) -> list[str]:
    """udpin: vehicles nobody will ever answer on (free ports on 127.0.0.1)."""
    return [a for _ in range(n) for a in ("--vehicle", f"udpin:127.0.0.1:{free_udp_port()}")]


@pytest.mark.parametrize(
    "extra, needle",
    [
        (["--gcs-out", "udpout:14550"], "--gcs-out = 'udpout:14550'"),
        (["--vehicle", "tcp:127.0.0.1:port"], "--vehicle = 'tcp:127.0.0.1:port'"),
        (
            ["--vehicle", "tcp://127.0.0.1:5760"],
            "--vehicle = 'tcp://127.0.0.1:5760': host '//127.0.0.1' is not an IP address",
        ),
        (["--gcs-out", "udpout:no-such-host.invalid:14550"], "does not resolve"),
        (["--gcs-sysid", "0"], "--gcs-sysid = '0': must be in 1..255"),
        (["--gcs-sysid", "256"], "--gcs-sysid = '256': must be in 1..255"),
        (["--gcs-sysid", "GCS"], "--gcs-sysid = 'GCS': not an integer"),
    ],
)
def test_bad_spellings_are_refused_before_any_vehicle_is_waited_for(tmp_path, capsys, extra, needle):
    mp = write_mission(tmp_path)
    vs = _silent_vehicles(4 if extra[0] != "--vehicle" else 3)  # never answer: a 120 s wait
    rc = main(["fly", str(mp), *vs, *extra, "--out", str(tmp_path / "run"), "--connect-timeout", "120"])
    out, err = capsys.readouterr()
    assert rc == 2, err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and needle in lines[0], err
    assert "connecting" not in out


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_a_signal_while_connecting_stops_at_once_closes_the_logs_and_exits_0(tmp_path, sig):
    mp = write_mission(tmp_path)
    out = tmp_path / "run"
    proc = start_planner(
        [
            sys.executable,
            "-m",
            "cropduster",
            "fly",
            str(mp),
            *_silent_vehicles(),
            "--out",
            str(out),
            "--connect-timeout",
            "120",
        ]
    )
    try:
        wait_line(proc, "connecting to 4 vehicles", 30)
        time.sleep(0.5)
        t0 = time.monotonic()
        proc.send_signal(sig)
        rc = proc.wait(20)  # the connect timeout is 120 s: only the signal can end it this soon
        took = time.monotonic() - t0
    finally:
        if proc.poll() is None:
            proc.kill()
    stdout, stderr = proc.communicate()
    print(f"{sig.name} during connect: exit {rc} after {took:.2f} s")
    assert rc == 0, stderr
    assert "nothing flew" in stdout, stdout
    assert stderr.strip() == "", stderr
    s = json.loads((out / "summary.json").read_text())
    assert s["stopped_by"] == "signal during connect" and s["ticks"] == 0
    assert (out / "readings.csv").read_text().splitlines() == [",".join(READING_COLUMNS)]
    assert (out / "decisions.jsonl").read_text() == ""


def _world(mp, log_dir, port: int, speedup: float, *extra_params) -> EmulatorThread:
    """start_world with extra autopilot parameters on every vehicle."""
    mission = load_mission(mp)
    cfg = emulator_config_for(
        mission,
        EmulatorConfig(
            base_port=0,
            speedup=speedup,
            boot_s=BOOT_S,
            params=spray_drone() + tuple(extra_params),
            log_dir=log_dir,
        ),
    )
    th = EmulatorThread(cfg, world_factory(mission, sensors_out=("127.0.0.1", port), log_dir=log_dir))
    th.start()
    return th


def test_a_vehicle_ignoring_its_targets_is_pumped_off_and_out_of_the_coverage_gcs_sysid_77(tmp_path):
    """Mid-flight a pilot's GCS puts vehicle 1 in LOITER: it ignores every target from then on
    (as real ArduCopter ignores one outside an enabled fence), silently for the planner. The link's
    progress watchdog must be acted on: a safety intervention logged, that drone's pump off and
    out of the CVT while it does not progress. Our heartbeat goes out as --gcs-sysid 77, the
    vehicles' MAV_GCS_SYSID."""
    mp = write_mission(tmp_path, t_end=90.0)
    port = free_udp_port()
    emu = tmp_path / "emu"
    th = _world(mp, emu, port, SPEEDUP, ("MAV_GCS_SYSID", 77))
    out = tmp_path / "run"
    proc = start_planner(fly_command(mp, th, out, port, "--gcs-sysid", "77", speedup=SPEEDUP))
    try:
        wait_line(proc, "vehicles connected", 60)
        time.sleep(35.0 / SPEEDUP)  # spraying by then
        pilot = Gcs(th.addresses[0][1], source_system=200)
        try:
            assert pilot.set_mode(5, timeout=5.0) is not None  # LOITER
        finally:
            pilot.close()
        stdout, stderr = proc.communicate(timeout=120)
        ignored = th.emu.vehicles[0].stats.ignored.get("setpoint_not_guided", 0)
    finally:
        if proc.poll() is None:
            proc.kill()
        th.stop()
    assert proc.returncode == 0, stderr
    assert ignored > 0  # the vehicle really did drop our targets
    dec = decisions(out)
    # flagged by its HEARTBEAT's mode (off_control: not GUIDED) or by the progress watchdog
    rules = ("off_control", "no_progress")
    flagged = [
        rec
        for rec in dec
        if any(iv["rule"] in rules and iv["vehicle"] == 0 for iv in rec.get("interventions", []))
    ]
    assert flagged, "vehicle 1 was never flagged"
    for rec in flagged:  # pump off and out of the coverage whenever flagged
        assert rec["rates"][0] == 0.0 and not rec["in_coverage"][0], rec
        iv = next(iv for iv in rec["interventions"] if iv["rule"] in rules)
        assert "mode LOITER" in iv["detail"], iv
    t_flag = flagged[0]["t"]
    assert any(
        e.get("kind") == "exclude" and e["vehicle"] == 0
        for rec in dec
        if rec["t"] == t_flag
        for e in rec.get("events", [])
    ), "not excluded from the CVT"
    # its pump off on the vehicle itself: nothing sprayed a pump command's round trip (0.25 wall s
    # on a loaded machine) after the watchdog said so (its event's mission time: ticks may lag).
    # Emulator time = mission time + the offset its sensors' stamps show (least-delayed reading)
    s = json.loads((out / "summary.json").read_text())
    t_said = next(
        t for t, what in s["vehicles"][0]["events"] if what.startswith(("no progress:", "not flown by"))
    )
    offset = max(float(r["t"]) - float(r["t_received_s"]) for r in readings_rows(out))
    for row in tracks(emu):
        if row["sysid"] == "1" and float(row["t_s"]) - offset > t_said + 0.25 * SPEEDUP:
            assert float(row["spray_fraction"]) == 0.0, (row, t_said, offset)
    assert all(abs(v - SPEEDUP) < 0.1 * SPEEDUP for v in s["vehicle_speedup"]), s["vehicle_speedup"]
    for sysid in range(1, 5):  # the emulator's own record: our heartbeats came from 77
        hb = {
            m.get_srcSystem()
            for m in emulator_tlog(tmp_path, sysid)
            if m.get_type() == "HEARTBEAT" and m.type == 6
        }  # MAV_TYPE_GCS
        assert hb == {77}, hb


def test_vehicles_at_another_speedup_than_fly_are_caught_and_the_flight_stopped(tmp_path):
    """The emulator at 10x, `fly --speedup 1`: the vehicles' time_boot_ms runs 10x our clock."""
    mp = write_mission(tmp_path)
    port = free_udp_port()
    th = _world(mp, tmp_path / "emu", port, 10.0)
    out = tmp_path / "run"
    try:
        r = run_planner(fly_command(mp, th, out, port, speedup=1.0), timeout=120)
        time.sleep(1.0)  # 10 vehicle s: RTL under way or landed
        after = [(v.armed, v.mode, v.spray_fraction) for v in th.emu.vehicles]
    finally:
        th.stop()
    assert r.returncode == 2, r.stderr
    lines = [ln for ln in r.stderr.strip().splitlines() if "error" in ln]  # not the warnings
    assert len(lines) == 1 and "--speedup 1 but vehicle" in lines[0], r.stderr
    measured = float(lines[0].split("runs at speedup ")[1].split()[0])
    assert abs(measured - 10.0) < 1.0, lines[0]
    s = json.loads((out / "summary.json").read_text())
    assert s["stopped_by"] == "speedup_mismatch"
    for armed, mode, spray in after:  # stopped cleanly: pump off, home or on the ground
        assert spray == 0.0 and (not armed or mode in (6, 9)), after  # RTL, LAND


def test_a_forced_autopilot_the_heartbeat_contradicts_is_refused_before_flying(tmp_path):
    mp = write_mission(tmp_path)
    port = free_udp_port()
    th = _world(mp, tmp_path / "emu", port, SPEEDUP)  # ArduCopter flavour
    out = tmp_path / "run"
    try:
        r = run_planner(fly_command(mp, th, out, port, "--autopilot", "px4"), timeout=120)
        armed = [v.armed for v in th.emu.vehicles]
    finally:
        th.stop()
    assert r.returncode == 2, r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1, r.stderr  # one line, no MAVSDK chatter
    assert "--autopilot = 'px4': vehicle tcp:127.0.0.1:" in lines[0], lines[0]
    assert "says ardupilot in its HEARTBEAT" in lines[0], lines[0]
    assert not any(armed)


class _RefusingLink(FakeLink):
    """Acknowledges a pump on, refuses every pump off (a backend that does not fit the vehicle)."""

    async def set_spray(self, rate: float) -> None:
        self.sent.append(rate)
        if rate == 0.0:
            raise LinkError(f"vehicle {self.state.system_id}: DO_SET_SERVO 9 1000 refused (result 4)")
        self.state.spray_rate = rate


def test_a_pump_off_refused_at_the_stop_is_logged_and_exits_1(tmp_path, capsys):
    from cropduster.cli.fly import exit_code

    mission = load_mission(write_mission(tmp_path))
    links = [FakeLink(1), _RefusingLink(2), FakeLink(3), FakeLink(4)]

    async def main() -> Service:
        svc, pumps = await pumping_service(mission, links, tmp_path / "run", 0.5)
        await asyncio.sleep(0.05)
        for p in pumps:
            p.cancel()
        await svc.finish()
        svc.run.summary(svc.summary())
        svc.run.close()
        return svc

    svc = asyncio.run(main())
    s = json.loads((tmp_path / "run" / "summary.json").read_text())
    assert s["pump_off_refused_at_stop"] == [1]
    assert any("pump off not confirmed" in e for e in s["vehicles"][1]["errors"]), s["vehicles"][1]
    assert links[1].sent[-1] == "land"  # it still comes down
    capsys.readouterr()
    assert exit_code(svc.summary()) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "not confirmed by vehicle(s) 2" in err[0], err
    assert exit_code({**s, "pump_off_refused_at_stop": []}) == 0


def test_boot_time_of_real_mavlink_frames_and_the_clock_rate_through_late_frames():
    from pymavlink.dialects.v20 import ardupilotmega as mav2

    from cropduster.service.clocks import ClockCheck, boot_ms

    for v1 in (False, True):
        m = mav2.MAVLink(None, srcSystem=3, srcComponent=1)
        m.WIRE_PROTOCOL_VERSION = "1.0" if v1 else "2.0"
        frame = m.global_position_int_encode(123456, 1, 2, 3, 4, 0, 0, 0, 0).pack(m)
        assert boot_ms(frame) == 123456
        small = m.global_position_int_encode(7, 0, 0, 0, 0, 0, 0, 0, 0).pack(m)  # v2 trims zeros
        assert boot_ms(small) == 7
        assert boot_ms(m.heartbeat_encode(6, 8, 0, 0, 4, 3).pack(m)) is None
    # a vehicle at 10x, frames every 0.02 s wall, one in three delayed by up to 0.15 s
    rng = np.random.default_rng(1)
    for expected, flagged in ((10.0, False), (1.0, True), (25.0, True), (8.0, False)):
        c = ClockCheck(expected)
        for k in range(200):  # 4 wall s: enough for a verdict at any of these speedups
            w = 0.02 * k
            c.sample(w + (rng.uniform(0, 0.15) if k % 3 == 0 else 0.0), 100.0 + 10.0 * w)
        assert c.rate() == pytest.approx(10.0, rel=0.02)
        assert (c.mismatch() is not None) == flagged, (expected, c.rate())


def test_fly_awaits_every_task_it_started_and_ends_with_the_pumps_off(tmp_path, monkeypatch):
    """fly() over test links to the end of its duration: when it returns, no task it started is
    left (pump tasks, watchdog, clock watch, take-offs: each ended and awaited under its
    TaskGroup), every pump was turned off before the RTL, and the run directory is complete."""
    from cropduster.service import lifecycle

    mission = load_mission(write_mission(tmp_path, at_end="land"))
    links = [FakeLink(k + 1) for k in range(4)]

    async def open_fake(cfg, *, before_px4=lambda: None):
        return links[int(cfg.connection.rsplit(":", 1)[1]) - 1]

    monkeypatch.setattr(lifecycle, "open_detected", open_fake)
    cfg = ServiceConfig(
        mission=mission,
        vehicles=tuple(f"udpin:127.0.0.1:{k + 1}" for k in range(4)),
        out=tmp_path / "run",
        duration_s=4.0,
        speedup=20.0,
        figures=False,
    )

    async def main():
        svc = await lifecycle.fly(cfg)
        return svc, asyncio.all_tasks() - {asyncio.current_task()}

    svc, left = asyncio.run(main())
    assert left == set(), left
    assert svc.stop_reason == "duration" and all(d.ready for d in svc.drones)
    for link in links:
        assert link.sent[-2:] == [0.0, "land"], link.sent
    s = json.loads((tmp_path / "run" / "summary.json").read_text())
    assert s["ticks"] == 9 and s["stopped_by"] == "duration"
