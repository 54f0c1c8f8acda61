"""The emulator's world held at time 0 until a start signal names the mission's time 0 (a
time.monotonic() stamp): no truth step and no reading before it, truth time = the stamp's
elapsed time x speedup after it, whatever the signal's own delay (sim/world.py)."""

from __future__ import annotations

import json
import os
import select
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

from cropduster.config import load_mission
from cropduster.sensors import decode
from cropduster_sim.emulator import DEFAULT_HOME
from cropduster_sim.vehicle import Vehicle, VehicleConfig
from cropduster_sim.world import World, parse_start_line, start_line

ROOT = Path(__file__).resolve().parents[2]
DEMO = ROOT / "missions" / "demo-field.toml"
SPEEDUP = 5.0
SMALL = ("vehicles.count=1", "vehicles.initial_m=[[20.0, 10.0]]", "model.nx=12", "model.ny=9")


def test_a_held_world_waits_for_its_start_then_runs_on_the_emulators_clock_minus_it(tmp_path):
    w = World(load_mission(DEMO, overrides=SMALL), [Vehicle(VehicleConfig(1, DEFAULT_HOME))], held=True)
    try:
        w.update(10.0)
        assert w.model.t == 0 and w.readings == [] and w.stats.steps == 0
        w.start(10.0)
        w.start(11.0)  # the first start counts
        w.update(14.0)
        assert w.model.t * w.ts == pytest.approx(4.0, abs=1e-9)  # 20 steps of 0.2 s
        assert w.readings[0][0] == pytest.approx(4.0)  # the first sample, at truth time 4 s
    finally:
        w.close()


def test_start_line_round_trip_and_refusals():
    assert parse_start_line(start_line(12345.678901234)) == 12345.678901234
    for bad in ("begin 1.0", "start", "start x", "start nan", "start 1 2"):
        with pytest.raises(ValueError, match="start signal"):
            parse_start_line(bad)


def _datagrams(rx: socket.socket, wall_s: float) -> list[tuple[float, bytes]]:
    """Every datagram received within ``wall_s``, with its time.monotonic() arrival."""
    out, end = [], time.monotonic() + wall_s
    while (left := end - time.monotonic()) > 0:
        if select.select([rx], [], [], left)[0]:
            out.append((time.monotonic(), rx.recv(65536)))
    return out


def test_cropduster_sim_world_start_stdin_starts_the_truth_at_the_stamp(tmp_path):
    mission = tmp_path / "m.toml"
    mission.write_text(load_mission(DEMO, overrides=SMALL).to_toml())
    rx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    rx.bind(("127.0.0.1", 0))
    cmd = [
        sys.executable,
        "-m",
        "cropduster_sim",
        "--mission",
        str(mission),
        "--speedup",
        str(SPEEDUP),
        "--base-port",
        "0",
        "--boot-s",
        "1",
        "--sensors-out",
        f"udp:127.0.0.1:{rx.getsockname()[1]}",
        "--log",
        str(tmp_path / "log"),
        "--world-start",
        "stdin",
    ]
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    proc = subprocess.Popen(
        cmd, stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env
    )
    try:
        assert proc.stdout is not None and proc.stdin is not None
        assert "vehicle 1 sysid 1 tcp:" in proc.stdout.readline()
        assert _datagrams(rx, 1.0) == []  # held: 5 simulated seconds, no reading
        proc.stdin.write("begin now\n")  # malformed: named on stderr, nothing starts
        proc.stdin.flush()
        assert _datagrams(rx, 0.5) == []
        t0 = time.monotonic() - 0.4  # the mission's time 0 was 2 simulated seconds ago
        proc.stdin.write(start_line(t0))
        proc.stdin.write(start_line(t0 + 100.0))  # a second start changes nothing
        proc.stdin.flush()
        got = _datagrams(rx, 1.5)
    finally:
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=30)
        rx.close()
    assert proc.returncode == 0, err[-2000:]
    assert "cropduster-sim: error: start signal = 'begin now'" in err
    assert len(got) > 10
    # each reading is stamped with the truth's time at its sample: at most its arrival's mission
    # time, and at most 1 simulated second (0.2 s of wall: a busy machine's late tick) before it
    for arrived, data in got:
        lag = (arrived - t0) * SPEEDUP - decode(data).t
        assert -0.05 <= lag <= 1.0, lag
    first = decode(got[0][1]).t
    assert 1.5 <= first <= 4.0, first  # the truth caught up to the stamp's 2 s at once
    amount = json.loads((tmp_path / "log" / "amount.json").read_text())
    assert amount["start_s"] > 5.0  # emulator seconds: held through the first 7.5 s


def test_world_start_stdin_needs_a_mission(capsys):
    from cropduster_sim.__main__ import main

    assert main(["--world-start", "stdin"]) == 2
    err = capsys.readouterr().err.strip()
    assert err == "cropduster-sim: error: --world-start = 'stdin': needs --mission (the world)"
