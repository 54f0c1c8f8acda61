"""The readings `cropduster world --sensors-out udp:HOST:PORT` sends: one JSON datagram per
reading in the readings format (cropduster.sensors), from the mission's ground sensors at their
places and the drone's own sensor where the drone stands."""

from __future__ import annotations

import json
import socket
import threading

import numpy as np

from cropduster.cli.main import main
from cropduster.config import load_mission
from cropduster.sensors import FIELDS, Reading, decode
from cropduster.simulation.world import drone_sensor_id
from tests.observer.test_world_service import HOTSPOT, MISSION, OBSERVED_SPEEDUP, start_emulator

SETS = (
    "vehicles.count=1",
    f"vehicles.initial_m={json.dumps(HOTSPOT[:1])}",
    "model.nx=30",
    "model.ny=22",
    "sensors.mesh=[4, 3]",  # a few sensors: every datagram fits the receiver's buffer
    "sensors.period_s=2.0",
)


class _Receiver:
    """Every datagram arriving on a loopback UDP port, read on a thread of its own."""

    def __init__(self) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(0.1)
        self.port = self.sock.getsockname()[1]
        self.data: list[bytes] = []
        self._done = threading.Event()
        self._thread = threading.Thread(target=self._read, daemon=True)
        self._thread.start()

    def _read(self) -> None:
        while not self._done.is_set():
            try:
                self.data.append(self.sock.recv(65536))
            except TimeoutError:
                continue

    def close(self) -> list[bytes]:
        self._done.set()
        self._thread.join(5)
        self.sock.close()
        return self.data


def test_world_sends_its_readings_as_datagrams_that_decode(tmp_path, capsys):
    """`world --sensors-out udp:127.0.0.1:PORT` on the emulator for 30 s of world time: every
    datagram is one JSON object with exactly the readings' keys that cropduster.sensors.decode
    takes as a Reading; the ground sensors are the mission's, at their places, the drone's own
    sensor is where the drone stands (its start point), each sample reads every ground sensor,
    and the datagrams are the readings the world logged in readings.jsonl."""
    mission = load_mission(MISSION, overrides=SETS)
    th = start_emulator(mission, None, speedup=OBSERVED_SPEEDUP)
    rx = _Receiver()
    try:
        end = th.emu.clock.now() + 30.0  # world seconds are the vehicle's boot seconds
        argv = ["world", MISSION, *(a for s in SETS for a in ("--set", s))]
        argv += [
            "--observe",
            f"tcp:127.0.0.1:{th.addresses[0][1]}",
            "--sensors-out",
            f"udp:127.0.0.1:{rx.port}",
        ]
        argv += ["--speedup", str(OBSERVED_SPEEDUP), "--duration", f"{end:.1f}", "--out", str(tmp_path / "w")]
        code = main(argv)
    finally:
        data = rx.close()
        th.stop()
    assert code == 0, capsys.readouterr().err
    summary = json.loads((tmp_path / "w" / "summary.json").read_text())
    assert summary["readings_sent"] > 0
    ids = list(mission.sensors.sensor_ids)
    places = {s: tuple(p) for s, p in zip(ids, np.asarray(mission.sensors.positions_m).tolist(), strict=True)}
    drone = drone_sensor_id(1)
    start = HOTSPOT[0]
    readings = []
    for d in data:
        obj = json.loads(d)
        assert sorted(obj) == sorted(FIELDS), obj
        r = decode(d)
        assert isinstance(r, Reading)
        readings.append(r)
    assert 0 < len(readings) <= summary["readings_sent"]
    by_t: dict[float, set] = {}
    for r in readings:
        by_t.setdefault(r.t, set()).add(r.sensor)
        if r.sensor == drone:
            assert np.hypot(r.x_m - start[0], r.y_m - start[1]) < 1.0, r
        else:
            assert (r.x_m, r.y_m) == places[r.sensor], r
        assert 0.0 <= r.t <= end
    assert len(by_t) >= 2  # the sampling repeats (a truth catching up samples only its newest time)
    assert all(set(ids) <= seen for seen in by_t.values())  # every ground sensor, each sample
    assert any(drone in seen for seen in by_t.values())
    logged = set((tmp_path / "w" / "readings.jsonl").read_text().splitlines())
    assert {d.decode() for d in data} <= logged
