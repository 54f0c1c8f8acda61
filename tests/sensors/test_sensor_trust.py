"""Sensors an attacker on the farm's network cannot steer, over real UDP sockets on 127.0.0.1:
the clock offset poisoned neither by invented ids nor by a minority of registered ones (defect 2),
only registered ids at their registered positions and, with keys, only signed fresh datagrams
accepted (defect 5), a flood that neither starves the readings nor goes uncounted (defect 6),
and memory and disk that stay bounded whatever the ids (defect 7)."""

from __future__ import annotations

import asyncio
import socket
import time
from collections.abc import Callable, Sequence

import numpy as np
import pytest

from cropduster.config import load_mission
from cropduster.sensors import Reading, ReadingValidator, encode
from cropduster.sensors.auth import SensorKeys, Signer, sign
from cropduster.sensors.clock import ClockOffset
from cropduster.sensors.ingest import ReadingQueue, SensorSpec, UdpReader, open_sensors
from cropduster.sensors.limits import SAMPLE_BURST, SAMPLE_PER_S
from cropduster.service.lifecycle import Service
from cropduster.service.options import ServiceConfig
from tests.service_helpers import FakeLink, free_udp_port, readings_rows, write_mission

OFF = 1000.0  # the sensor network's clock: mission clock + 1000 s
KEY = bytes(range(32))


class _Clock:
    """A mission clock the test sets (the service stamps each arrival with it)."""

    def __init__(self) -> None:
        self.t = 0.0

    def now(self) -> float:
        return self.t

    def at(self, wall: float) -> float:
        return self.t


def _service(tmp_path, mission, clock: _Clock) -> Service:
    cfg = ServiceConfig(mission=mission, vehicles=("a", "b", "c", "d"), out=tmp_path / "run")
    return Service(cfg, links=[FakeLink(k + 1) for k in range(4)], clock=clock)  # type: ignore[arg-type]


async def _deliver(svc: Service, port: int, datagrams: Sequence[bytes], tx: socket.socket) -> None:
    """Send every datagram to the planner's socket and wait until its queue has seen them all."""
    want = svc.queue.received + len(datagrams)
    for d in datagrams:
        tx.sendto(d, ("127.0.0.1", port))
    deadline = time.monotonic() + 10.0
    while svc.queue.received + svc.queue.kernel_drops < want and time.monotonic() < deadline:
        await asyncio.sleep(0.01)
    assert svc.queue.received == want, (svc.queue.received, want, svc.queue.kernel_drops)


def _genuine(mission, t: float, pack: Callable[[Reading], bytes] = encode) -> list[bytes]:
    """One sample of every registered ground sensor at its position, taken at mission time t."""
    xy = mission.sensors.positions_m
    return [pack(Reading(k, OFF + t, float(x), float(y), 0.5)) for k, (x, y) in enumerate(xy)]


def _over_udp(tmp_path, mission, script: Callable[..., object], deliver: Callable | None = None) -> Service:
    """Run `script(svc, clock, send, port)` against a service listening on a real UDP socket."""
    port = free_udp_port()
    clock = _Clock()
    svc = _service(tmp_path, mission, clock)
    deliver = deliver or _deliver

    async def main() -> None:
        await svc.connect()
        close = await open_sensors(SensorSpec("udp", "127.0.0.1", port), svc.queue)
        tx = [socket.socket(socket.AF_INET, socket.SOCK_DGRAM) for _ in range(2)]  # gateway, attacker
        try:
            await script(svc, clock, lambda data, src=0: deliver(svc, port, data, tx[src]), port)  # type: ignore[misc]
        finally:
            for s in tx:
                s.close()
            await close()
            svc.run.close()

    asyncio.run(main())
    return svc


# ---------------------------------------------------------------------------- defect 2
def test_the_clock_offset_cannot_be_poisoned_by_invented_ids_or_a_minority_of_registered_ones(tmp_path):
    """320 datagrams under new ids stamped 10^6 s ahead (the attack that made every genuine
    reading stale), then a third of the registered ids stamped 10^6 s ahead once the offset has
    settled: every genuine reading is accepted at its own mission time, the offset stays the
    network's, and the liars are refused."""
    mission = load_mission(write_mission(tmp_path))
    n = mission.sensors.count
    kept: list[int] = []

    async def script(svc: Service, clock: _Clock, send, port: int) -> None:
        for k in range(20):
            t = 2.0 * k
            clock.t = t
            await send(_genuine(mission, t))
            if k == 3:
                await send(
                    [encode(Reading(5000 + i, OFF + t + 1e6, 30.0, 30.0, 50.0)) for i in range(320)], 1
                )
            if k == 14:  # past the settling window (sensors.max_age_s = 20 s after the first)
                liars = range(0, n, 3)
                xy = mission.sensors.positions_m
                await send([encode(Reading(i, OFF + t + 1e6, *map(float, xy[i]), 50.0)) for i in liars], 1)
            got = svc.ingest(t)
            kept.append(len(got))
            assert got.times is not None and np.all(got.times == t)  # its own mission time

    svc = _over_udp(tmp_path, mission, script)
    assert kept == [n] * 20
    assert svc.validator.offset_s == pytest.approx(OFF)
    c = svc.validator.counts
    assert c["unregistered"] + c["rate"] == 320 and c["unregistered"] > 0  # the burst beyond its share: rate
    assert svc.validator.counts["future"] == len(range(0, n, 3))
    assert svc.validator.counts["stale"] == 0 and svc.validator.counts["accepted"] == 20 * n


def test_even_every_registered_sensor_together_moves_the_offset_one_step_a_minute():
    """The offset follows the sensors' median both ways, but at most sensors.max_clock_step_s
    per minute once settled: a whole network that jumps 1000 s moves it by the steps allowed."""
    c = ClockOffset(10, tolerance_s=2.0, max_step_s=2.0, window_s=20.0)
    slots = np.arange(10)
    c.update(slots, np.zeros(10), 0.0)
    for t in np.arange(2.0, 30.0, 2.0):
        c.update(slots, np.zeros(10), t)
    assert c.offset_s == 0.0 and not c.settling(30.0)
    for t in np.arange(30.0, 150.0, 2.0):  # two minutes of a network 1000 s ahead
        c.update(slots, np.full(10, 1000.0), t)
    assert c.median_s == 1000.0
    assert 2.0 < c.offset_s <= 2.0 + 2.0 * 2.0 + 1e-9  # the step held, and two minutes' worth
    back = c.offset_s
    for t in np.arange(150.0, 300.0, 2.0):  # back: it returns, one step a minute
        c.update(slots, np.full(10, -3.0), t)
    assert back - c.offset_s <= 2.0 + 2.0 * 2.5 + 1e-9  # the old bounds age out first (2 windows)
    for t in np.arange(300.0, 600.0, 2.0):
        c.update(slots, np.full(10, -3.0), t)
    assert c.offset_s == pytest.approx(-3.0)


# ---------------------------------------------------------------------------- defect 5
def test_only_registered_ids_at_their_positions_are_accepted(tmp_path):
    """Unlisted ids and a listed id reporting from a second position are refused by reason;
    a blob of 40 invented ids inside the no-spray zone never reaches the estimate."""
    mission = load_mission(write_mission(tmp_path))
    xy = mission.sensors.positions_m

    async def script(svc: Service, clock: _Clock, send, port: int) -> None:
        clock.t = 2.0
        blob = [encode(Reading(900 + i, OFF + 2.0, 50.0, 65.0, 2000.0)) for i in range(40)]
        moved = [encode(Reading(3, OFF + 2.0, float(xy[3][0]) + 30.0, float(xy[3][1]), 2000.0))]
        await send([*blob, *moved], 1)
        await send(_genuine(mission, 2.0)[4:])
        got = svc.ingest(2.0)
        assert sorted(got.sensors) == list(range(4, len(xy)))

    svc = _over_udp(tmp_path, mission, script)
    assert svc.validator.counts["unregistered"] == 40 and svc.validator.counts["position"] == 1
    rows = readings_rows(tmp_path / "run")
    assert {r["reason"] for r in rows if r["sensor"] == "3"} == {"position"}


def test_with_keys_only_signed_fresh_datagrams_are_accepted(tmp_path):
    """sensors.keys: a genuine signed sample is accepted; the same datagrams again (replayed),
    unsigned ones, ones signed with another key (forged) and a registered key's datagram for an
    id nobody registered are refused with their reasons, counted, and sampled in readings.csv."""
    keys = tmp_path / "keys.csv"
    keys.write_text(f"*,{KEY.hex()}\n")
    path = write_mission(tmp_path)
    path.write_text(path.read_text().replace("[sensors]\n", f'[sensors]\nkeys = "{keys}"\n'))
    mission = load_mission(path)
    n = mission.sensors.count
    signer = Signer(SensorKeys(shared=KEY))

    async def script(svc: Service, clock: _Clock, send, port: int) -> None:
        clock.t = 2.0
        good = _genuine(mission, 2.0, signer.sign)
        await send(good)
        assert len(svc.ingest(2.0)) == n
        clock.t = 4.0
        forged = [
            sign(Reading(k, OFF + 4.0, *map(float, mission.sensors.positions_m[k]), 9.0), 10**18, bytes(32))
            for k in range(5)
        ]
        stranger = [sign(Reading(777, OFF + 4.0, 30.0, 30.0, 9.0), 10**18, KEY)]
        await send([*good, *_genuine(mission, 4.0), *forged, *stranger], 1)
        assert len(svc.ingest(4.0)) == 0

    svc = _over_udp(tmp_path, mission, script)
    c = svc.validator.counts
    assert (c["replayed"], c["unsigned"], c["forged"], c["unregistered"]) == (n, n, 5, 1)
    reasons = [
        r["reason"].split(":")[0] for r in readings_rows(tmp_path / "run") if r["status"] == "rejected"
    ]
    for reason, count in (("replayed", n), ("unsigned", n), ("forged", 5), ("unregistered", 1)):
        assert reasons.count(reason) == min(count, SAMPLE_BURST), reason


# ---------------------------------------------------------------------------- defect 6
def test_a_flooding_source_gets_its_share_and_the_genuine_readings_all_theirs(tmp_path):
    """A source sending 40 times what the whole network sends is cut to its share before its
    datagrams are parsed (counted as 'rate'); every genuine reading from the gateway's own
    source is accepted."""
    mission = load_mission(write_mission(tmp_path))
    n = mission.sensors.count
    flood_tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    kept: list[int] = []

    async def script(svc: Service, clock: _Clock, send, port: int) -> None:
        junk = encode(Reading(5, OFF, 10.0, 10.0, 1.0))
        for k in range(6):
            t = 2.0 * k
            clock.t = t
            for _ in range(40 * n):
                flood_tx.sendto(junk, ("127.0.0.1", port))
            await send(_genuine(mission, t))
            kept.append(len(svc.ingest(t)))

    try:
        svc = _over_udp(tmp_path, mission, script, _deliver_at_least)
    finally:
        flood_tx.close()
    assert kept == [n] * 6
    assert svc.validator.counts["rate"] > 30 * n * 6 - svc.queue.kernel_drops
    rows = readings_rows(tmp_path / "run")
    rate_rows = sum(r["reason"].startswith("rate") for r in rows)
    assert svc.validator.counts["rate"] > rate_rows >= SAMPLE_BURST  # sampled: a burst, then 20/s
    assert rate_rows <= SAMPLE_BURST + 12 * SAMPLE_PER_S


async def _deliver_at_least(svc: Service, port: int, datagrams: Sequence[bytes], tx: socket.socket) -> None:
    """Send the datagrams after whatever else is in flight, and wait until the socket is empty:
    at least as many datagrams read or dropped since as were sent here (the socket is FIFO),
    and then the count still for 0.2 s."""
    base = svc.queue.received + svc.queue.kernel_drops
    for d in datagrams:
        tx.sendto(d, ("127.0.0.1", port))
    last, still = -1, 0
    while still < 10 or last - base < len(datagrams):
        await asyncio.sleep(0.02)
        now = svc.queue.received + svc.queue.kernel_drops
        still = still + 1 if now == last else 0
        last = now


def test_the_kernels_drops_on_a_full_socket_buffer_are_counted():
    """SO_RXQ_OVFL: datagrams the kernel dropped because nobody read the socket are counted, so
    that received + dropped is exactly what was sent."""
    rx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    rx.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
    rx.bind(("127.0.0.1", 0))
    rx.setblocking(False)
    queue = ReadingQueue()
    reader = UdpReader(rx, queue)
    tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sent = 2000
    for k in range(sent):
        tx.sendto(encode(Reading(k, 0.0, 1.0, 1.0, 1.0)), rx.getsockname())
    for _ in range(sent):
        reader.readable()
    dropped = sent - queue.received
    assert dropped > 0
    tx.sendto(encode(Reading(0, 1.0, 1.0, 1.0, 1.0)), rx.getsockname())  # carries the count
    reader.readable()
    tx.close()
    rx.close()
    assert queue.kernel_drops == dropped


# ---------------------------------------------------------------------------- defect 7
def test_distinct_ids_cost_no_memory_and_readings_csv_stays_sampled(tmp_path):
    """100 000 readings under distinct invented ids: the validator keeps state for the registered
    sensors only, every refusal is counted exactly, and readings.csv keeps every accepted reading
    but only a sample of the rejected (per reason SAMPLE_BURST at once, then SAMPLE_PER_S per
    mission second)."""
    mission = load_mission(write_mission(tmp_path))
    n = mission.sensors.count
    clock = _Clock()
    svc = _service(tmp_path, mission, clock)
    v: ReadingValidator = svc.validator
    svc.queue.limiter = None  # one source here: the validator's bounds alone (the share: above)
    size = (len(v.registry), v._last.nbytes)
    for s in range(10):
        clock.t = float(s)
        for i in range(10_000):
            svc.queue.put_data(encode(Reading(10_000 * s + i + n, OFF + s, 30.0, 30.0, 1.0)))
        for d in _genuine(mission, float(s)) if s % 2 == 0 else []:
            svc.queue.put_data(d)
        svc.ingest(float(s))
    svc.run.close()
    assert (len(v.registry), v._last.nbytes) == size
    assert v.counts["unregistered"] == 100_000 and v.counts["accepted"] == 5 * n
    rows = readings_rows(tmp_path / "run")
    assert sum(r["status"] == "accepted" for r in rows) == 5 * n
    assert sum(r["status"] == "rejected" for r in rows) == SAMPLE_BURST + 9 * SAMPLE_PER_S


# ---------------------------------------------------------------------------- the mission keys
def test_a_registry_file_names_the_ids_and_bad_files_are_one_line(tmp_path):
    """sensors.registry in place of the mesh: its ids and positions are the mission's sensors
    (the world reports them); a bad row, or a keys file that is not there, is one line naming
    the file."""
    from cropduster.config import ConfigError
    from cropduster.sensors.registry import registry_for

    reg = tmp_path / "registry.csv"
    reg.write_text(f"id,x_m,y_m,key\nnorth-1,20.0,30.0,{KEY.hex()}\n7,60.0,40.0,\n")
    path = write_mission(tmp_path)
    text = path.read_text()
    start = text.index("[sensors]\n") + len("[sensors]\n")
    mesh_line = text[start:].splitlines()[0]
    assert mesh_line.startswith("mesh")
    path.write_text(text.replace(mesh_line, f'registry = "{reg}"\nposition_tolerance_m = 2.0'))
    m = load_mission(path)
    assert m.sensors.sensor_ids == ("north-1", 7) and m.sensors.positions_m.tolist() == [[20, 30], [60, 40]]
    r = registry_for(m)
    assert r.ids[:2] == ("north-1", 7) and "drone-1" in r and r.keys.key_for("north-1") == KEY
    v = ReadingValidator(m)
    got = v.check([Reading("north-1", 1.0, 21.0, 30.0, 1.0), Reading(7, 1.0, 63.0, 40.0, 1.0)], 1.0)
    assert [r.sensor for r in got.accepted] == ["north-1"] and [w for _, w in got.rejected] == ["position"]
    reg.write_text("id,x_m,y_m\nnorth-1,20.0,east\n")
    with pytest.raises(ConfigError, match="row 2, y_m") as exc:
        load_mission(path)
    assert "\n" not in str(exc.value)
    path.write_text(text.replace("[sensors]\n", '[sensors]\nkeys = "missing-keys.csv"\n'))
    with pytest.raises(ConfigError, match="sensors.keys.*missing-keys.csv"):
        load_mission(path)
