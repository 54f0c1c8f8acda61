"""Helpers for the planner-service tests: a small mission written by the test, the emulator
hosting its world on ephemeral ports, `cropduster fly` as a subprocess, and log readers."""

from __future__ import annotations

import asyncio
import csv
import json
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
from shapely.geometry import Point, Polygon

from cropduster.config import load_mission
from cropduster.link.vehicle import LinkConfig, VehicleLink
from cropduster_sim.emulator import EmulatorConfig, EmulatorThread
from cropduster_sim.testing import spray_drone
from cropduster_sim.world import emulator_config_for, world_factory
from tests.link_helpers import read_tlog

SPEEDUP = 25.0
BOOT_S = 4.0
FIELD = [[0.0, 0.0], [120.0, 0.0], [120.0, 90.0], [0.0, 90.0]]
NO_SPRAY = [[40.0, 55.0], [60.0, 55.0], [60.0, 75.0], [40.0, 75.0]]
ORIGIN = (41.98702, -93.63125, 300.0)

MISSION = """
name = "service-test"
[field]
polygon_m = {field}
no_spray_m = [{no_spray}]
origin = {{ lat_deg = {lat}, lon_deg = {lon}, alt_m = {alt} }}
scale_m = 120.0
time_scale_s = 100.0
[model]
alpha = 0.8
beta = 2.0
diffusivity = 0.01
nx = 24
ny = 18
dt = 0.005
history = "fast"
tolerance = 1e-9
[model.boundary]
kind = "neumann"
flux = 0.0
[[sources]]
position_m = [90.0, 25.0]
rate = "20*exp(-t)"
[sensors]
mesh = [12, 9]
noise_std = 0.05
period_s = 2.0
collocated = true
[vehicles]
pump_servo = 9
count = 4
initial_m = [[15.0, 8.0], [35.0, 8.0], [55.0, 8.0], [75.0, 8.0]]
order = 2
kp = 0.002
kv = 0.02
max_speed_m_s = 6.0
max_accel_m_s2 = 2.0
spray_max_rate = 4.0
payload = {payload}
footprint_radius_m = 8.0
altitude_m = 4.0
link_timeout_s = 1.0
gcs_failsafe_timeout_s = {gcs_timeout}
refill_s = {refill_s}
fence_margin_m = 3.0
[control]
law = "{law}"
params = {{ k = {k} }}
start_s = 10.0
goal_period_s = 10.0
coverage = "distributed"
initial_radius_m = 20.0
delta_r_m = 10.0
swath_m = 16.0
[run]
t_end_s = {t_end}
outputs = {outputs}
seed = 1
at_end = "{at_end}"
"""


def write_mission(
    tmp_path: Path,
    *,
    t_end: float = 150.0,
    payload: float = 8.0,
    refill_s: float = 20.0,
    law: str = "original",
    k: float = 0.5,
    figures: bool = False,
    at_end: str = "rtl",
    gcs_timeout: float = 30.0,
) -> Path:
    """The test mission; figures only when a test looks at them (they cost seconds per run).
    ``gcs_timeout``: the vehicles' FS_GCS_TIMEOUT (s); 30 s is 1.2 s of wall time at 25x, so a
    busy test machine does not trip the GCS failsafe of a drone whose link is fine."""
    outputs = ["summary.json", "total.png", "snapshots.png"] if figures else ["summary.json"]
    p = tmp_path / "mission.toml"
    p.write_text(
        MISSION.format(
            field=FIELD,
            no_spray=NO_SPRAY,
            lat=ORIGIN[0],
            lon=ORIGIN[1],
            alt=ORIGIN[2],
            t_end=t_end,
            payload=payload,
            refill_s=refill_s,
            law=law,
            k=k,
            outputs=json.dumps(outputs),
            at_end=at_end,
            gcs_timeout=gcs_timeout,
        )
    )
    return p


def free_udp_port() -> int:
    """A UDP port on 127.0.0.1 that nothing is bound to (at the time of asking)."""
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    return port


def start_world(
    mission_path: Path,
    log_dir: Path,
    sensors_port: int,
    *,
    speedup: float = SPEEDUP,
    spraying: bool = True,
    **kw,
) -> EmulatorThread:
    """The emulator hosting the mission's world (ArduCopter flavour unless told), its pumps the
    spray drone's output 9, readings to the planner's UDP port."""
    mission = load_mission(mission_path)
    cfg = emulator_config_for(
        mission,
        EmulatorConfig(
            base_port=0, speedup=speedup, boot_s=BOOT_S, params=spray_drone(), log_dir=log_dir, **kw
        ),
    )
    th = EmulatorThread(
        cfg,
        world_factory(mission, sensors_out=("127.0.0.1", sensors_port), log_dir=log_dir, spraying=spraying),
    )
    th.start()
    return th


def fly_command(
    mission_path: Path,
    th: EmulatorThread,
    out: Path,
    sensors_port: int,
    *extra,
    speedup: float = SPEEDUP,
    sensors: str = "udp",
    vehicles: list[str] | None = None,
) -> list[str]:
    """``cropduster fly`` for the emulator's vehicles (or the connection strings ``vehicles``)."""
    cmd = [
        sys.executable,
        "-m",
        "cropduster",
        "fly",
        str(mission_path),
        "--sensors",
        f"{sensors}:127.0.0.1:{sensors_port}",
        "--out",
        str(out),
        "--speedup",
        str(speedup),
    ]
    for conn in vehicles or [f"tcp:127.0.0.1:{port}" for _, port in th.addresses]:
        cmd += ["--vehicle", conn]
    return cmd + [str(x) for x in extra]


def run_planner(cmd: list[str], timeout: float = 240.0) -> subprocess.CompletedProcess:
    """Run a planner command to its end (unbuffered output captured)."""
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    return subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, env=env)


def start_planner(cmd: list[str]) -> subprocess.Popen:
    """Start a planner command (stdout and stderr piped, unbuffered)."""
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    return subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)


def wait_line(proc: subprocess.Popen, needle: str, timeout: float = 60.0) -> str:
    """The planner's first stdout line containing `needle` (AssertionError after `timeout`)."""
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        line = proc.stdout.readline()
        if needle in line:
            return line
        if not line and proc.poll() is not None:
            raise AssertionError(f"planner exited {proc.returncode}: {proc.stderr.read()}")
    raise AssertionError(f"no {needle!r} from the planner in {timeout} s")


def stop(proc: subprocess.Popen, sig=signal.SIGTERM, timeout: float = 60.0) -> int:
    """Signal the planner and wait for its exit code."""
    proc.send_signal(sig)
    return proc.wait(timeout)


def decisions(out: Path) -> list[dict]:
    """The run's decisions.jsonl, one dict per tick."""
    return [json.loads(line) for line in (out / "decisions.jsonl").read_text().splitlines()]


def readings_rows(out: Path) -> list[dict]:
    """The run's readings.csv rows."""
    with open(out / "readings.csv", newline="") as fh:
        return list(csv.DictReader(fh))


def tracks(log_dir: Path) -> list[dict]:
    """The emulator's own track log (tracks.csv: every vehicle every simulated second)."""
    with open(log_dir / "tracks.csv", newline="") as fh:
        return list(csv.DictReader(fh))


def planner_tlogs(out: Path, types: tuple[str, ...] | None = None) -> dict[int, list]:
    """The planner's .tlog of each vehicle, by system id."""
    return {int(p.stem.split("-")[1]): read_tlog(p, types) for p in sorted(out.glob("vehicle-*.tlog"))}


def local_xy(lat_e7: int, lon_e7: int) -> tuple[float, float]:
    """Field metres of a degE7 position (the test origin)."""
    from cropduster.geo import GeoOrigin

    o = GeoOrigin(*ORIGIN)
    x, y, _ = o.to_enu(lat_e7 / 1e7, lon_e7 / 1e7, ORIGIN[2])
    return x, y


def field_polygons() -> tuple[Polygon, Polygon]:
    """The test field and its no-spray zone."""
    return Polygon(FIELD), Polygon(NO_SPRAY)


def setpoints_from_tlog(msgs: list) -> np.ndarray:
    """(x, y) of every SET_POSITION_TARGET_GLOBAL_INT the planner sent (field metres)."""
    pts = [local_xy(m.lat_int, m.lon_int) for m in msgs if m.get_type() == "SET_POSITION_TARGET_GLOBAL_INT"]
    return np.array(pts, dtype=float).reshape(-1, 2)


def spraying_rows_over(rows: list[dict], starts: np.ndarray, zone: Polygon, radius_m: float) -> list[dict]:
    """Emulator track rows with the pump running whose footprint touches ``zone``."""
    bad = []
    for r in rows:
        if float(r["spray_fraction"]) <= 0:
            continue
        i = int(r["sysid"]) - 1
        x = starts[i, 0] + float(r["east_m"])
        y = starts[i, 1] + float(r["north_m"])
        if Point(x, y).distance(zone) < radius_m:
            bad.append(r)
    return bad


class CutProxy:
    """A TCP hop between the planner and one emulated vehicle (a thread). ``cut`` drops what the
    vehicle sends (the planner hears nothing) while the planner's commands still pass; with
    ``both_ways`` it drops the planner's bytes too (a radio out of range: the vehicle hears
    nothing either). ``dropped`` / ``dropped_up`` count the bytes lost each way."""

    def __init__(self, target_port: int, both_ways: bool = False) -> None:
        import threading

        self.target = target_port
        self.cut = False
        self.both_ways = both_ways
        self.srv = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        self.srv.bind(("127.0.0.1", 0))
        self.srv.listen(1)
        self.port = self.srv.getsockname()[1]
        self._stop = False
        self.dropped = 0
        self.dropped_up = 0
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()

    def _run(self) -> None:
        """The thread's loop."""
        import select

        self.srv.settimeout(1.0)
        while not self._stop:
            try:
                a, _ = self.srv.accept()
            except TimeoutError:
                continue
            b = socket.create_connection(("127.0.0.1", self.target))
            try:
                while not self._stop:
                    r, _, _ = select.select([a, b], [], [], 0.2)
                    for s in r:
                        data = s.recv(65536)
                        if not data:
                            raise ConnectionError
                        if s is a and self.cut and self.both_ways:
                            self.dropped_up += len(data)
                        elif s is a:
                            b.sendall(data)
                        elif self.cut:
                            self.dropped += len(data)
                        else:
                            a.sendall(data)
            except OSError:
                pass
            finally:
                a.close()
                b.close()

    def close(self) -> None:
        """Stop and release what it holds."""
        self._stop = True
        self.thread.join(3)
        self.srv.close()


def emulator_events(log_dir: Path) -> list[dict]:
    """The emulator's event log rows."""
    with open(log_dir / "events.csv", newline="") as fh:
        return list(csv.DictReader(fh))


class SensorGateway:
    """A TCP sensor gateway (a thread): the emulator's UDP readings, one JSON line each, to the
    planner connected on ``port``. ``drop_after`` lines, it closes that connection once (a gateway
    restart) and serves the next; ``forwarded`` counts lines sent, ``drops`` connections closed."""

    def __init__(self, drop_after: int | None = None) -> None:
        import threading

        self.udp = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.udp.bind(("127.0.0.1", 0))
        self.udp.settimeout(0.2)
        self.udp_port = self.udp.getsockname()[1]
        self.srv = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        self.srv.bind(("127.0.0.1", 0))
        self.srv.listen(2)
        self.srv.settimeout(0.2)
        self.port = self.srv.getsockname()[1]
        self.drop_after = drop_after
        self.forwarded = 0
        self.drops = 0
        self.connections = 0
        self._stop = False
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()

    def _run(self) -> None:
        """The thread's loop."""
        client = None
        while not self._stop:
            if client is None:
                try:
                    client, _ = self.srv.accept()
                    self.connections += 1
                except TimeoutError:
                    continue
            try:
                data = self.udp.recv(65536)
            except TimeoutError:
                continue
            try:
                client.sendall(data + b"\n")
                self.forwarded += 1
            except OSError:
                client.close()
                client = None
                continue
            if self.drop_after is not None and self.forwarded == self.drop_after:
                client.close()
                client = None
                self.drops += 1
        if client is not None:
            client.close()

    def close(self) -> None:
        """Stop and release what it holds."""
        self._stop = True
        self.thread.join(3)
        self.srv.close()
        self.udp.close()


class GcsListener:
    """A pymavlink peer on udpin (a thread) keeping every message it hears (the --gcs-out end)."""

    def __init__(self) -> None:
        import threading

        from cropduster.link.codec import connect

        self.port = free_udp_port()
        self.conn = connect(f"udpin:127.0.0.1:{self.port}")
        self.msgs: list = []
        self._stop = False
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()

    def _run(self) -> None:
        """The thread's loop."""
        while not self._stop:
            m = self.conn.recv_match(blocking=True, timeout=0.2)
            if m is not None and m.get_type() != "BAD_DATA":
                self.msgs.append(m)

    def close(self) -> None:
        """Stop and release what it holds."""
        self._stop = True
        self.thread.join(3)
        self.conn.close()


async def pumping_service(mission, links, out: Path, rate: float, at_end: str = "land"):
    """A Service over `links` (test doubles, one per drone), connected, every drone ready and
    its pump task running at `rate` -> (service, pump tasks)."""
    from cropduster.service.lifecycle import Service
    from cropduster.service.options import ServiceConfig

    svc = Service(
        ServiceConfig(mission=mission, vehicles=tuple("abcd"[: len(links)]), out=out, at_end=at_end),
        links=links,
    )
    await svc.connect()
    pumps = [asyncio.get_running_loop().create_task(d.pump()) for d in svc.drones]
    for d in svc.drones:
        d.ready = True
        d.set_rate(rate)
    return svc, pumps


class FakeLink(VehicleLink):
    """A test double of VehicleLink (no MAVLink): armed, its telemetry always fresh, every pump
    command recorded in ``sent`` and acknowledged, and the end (rtl/land) recorded after it."""

    def __init__(self, sysid: int) -> None:
        super().__init__(LinkConfig(f"fake:{sysid}"))
        self.sent: list = []
        self.state.system_id, self.state.armed = sysid, True
        self.state.mode, self.state.alt_m, self.flying = "GUIDED", 4.0, True  # airborne in GUIDED
        self.state.x_m, self.state.y_m = 60.0, 20.0  # over the test field (FIELD), clear of NO_SPRAY
        self.state.last_telemetry_wall = float("inf")  # always fresh: the link rule stays quiet

    async def set_spray(self, rate: float) -> None:
        """Record the pump command and acknowledge it."""
        self.sent.append(rate)
        self.state.spray_rate = rate

    async def _end_flight(self, at_end: str) -> None:  # VehicleLink.finish: the pump off first
        """Record the end (rtl or land)."""
        self.sent.append(at_end)

    async def connect(self) -> None: ...
    async def prepare(self) -> None: ...
    async def arm_and_takeoff(self, alt_m: float) -> None: ...
    def set_target(self, sp) -> None: ...
    async def _hold_at(self, sp) -> None: ...
    async def close(self) -> None: ...
