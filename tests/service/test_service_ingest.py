"""The service's edges without vehicles: CLI errors (one line, exit 2), the bounded reading queue
(overflow counted and logged, never silent), the TCP line stream and the CSV replay reader, the
clock rule against a lying sensor, and the stop's pump-off against a link that swallows a cancel."""

from __future__ import annotations

import asyncio
import csv
import socket
import subprocess
import sys

import pytest

from cropduster.config import load_mission
from cropduster.sensors import Reading, encode
from cropduster.sensors.ingest import Malformed, ReadingQueue, open_sensors, parse_sensors, read_csv_readings
from cropduster.service.lifecycle import Service
from cropduster.service.options import ServiceConfig
from tests.service_helpers import FakeLink, pumping_service, readings_rows, write_mission


def _fly(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "cropduster", "fly", *args], capture_output=True, text=True, timeout=120
    )


def _closed_port() -> int:
    s = socket.socket()
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    return port


@pytest.mark.parametrize(
    "extra, needle",
    [
        (["--sensors", "udp:127.0.0.1"], "--sensors"),
        (["--speedup", "-3"], "--speedup"),
        (["--signing-key", "abc"], "--signing-key"),
        (["--set", "run.at_end=hover"], "run.at_end = 'hover': must be one of rtl, land"),
    ],
)
def test_bad_options_give_one_line_and_exit_2(tmp_path, extra, needle):
    mp = write_mission(tmp_path)
    vs = [a for p in range(4) for a in ("--vehicle", f"tcp:127.0.0.1:{_closed_port()}")]
    r = _fly(str(mp), *vs, "--out", str(tmp_path / "run"), *extra)
    assert r.returncode == 2, r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and needle in lines[0], r.stderr


def test_unreachable_vehicle_and_wrong_team_size_exit_2(tmp_path):
    mp = write_mission(tmp_path)
    vs = [a for p in range(4) for a in ("--vehicle", f"tcp:127.0.0.1:{_closed_port()}")]
    r = _fly(str(mp), *vs, "--out", str(tmp_path / "run"))
    assert r.returncode == 2
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "connection tcp:127.0.0.1:" in lines[0], r.stderr
    r = _fly(str(mp), *vs[:4], "--out", str(tmp_path / "run2"))
    assert r.returncode == 2
    assert r.stderr.strip().splitlines() == [
        line for line in r.stderr.strip().splitlines() if "--vehicle" in line
    ]
    assert "2 given" in r.stderr and "count = 4" in r.stderr


def test_queue_overflow_is_counted_and_logged_never_silent(tmp_path):
    mission = load_mission(write_mission(tmp_path))
    cfg = ServiceConfig(mission=mission, vehicles=("a", "b", "c", "d"), out=tmp_path / "run", queue_size=3)
    svc = Service(cfg)
    xy = mission.sensors.positions_m
    for k in range(5):
        svc.queue.put_data(encode(Reading(k, 1.0, *map(float, xy[k]), 0.5)))
    svc.queue.put_data(b'{"sensor": 1, "t": NaN}')  # malformed, and no room either
    got = svc.ingest(1.0)
    svc.run.close()
    assert len(got) == 3 and svc.queue.overflow == 3
    with open(tmp_path / "run" / "readings.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    assert [r["status"] for r in rows].count("accepted") == 3
    assert [r["reason"] for r in rows].count("overflow") == 3
    assert len(rows) == 6  # every input has its row


async def _line_server(lines_for_next_client):
    """A TCP sensor gateway on 127.0.0.1 (ephemeral port): each client gets the lines
    `lines_for_next_client()` returns, newline-terminated, then the connection closes."""

    async def serve(reader, writer):
        for line in lines_for_next_client():
            writer.write(line + b"\n")
        await writer.drain()
        writer.close()

    server = await asyncio.start_server(serve, "127.0.0.1", 0)
    return server, server.sockets[0].getsockname()[1]


def test_tcp_line_stream_and_csv_reader(tmp_path):
    async def main() -> list:
        lines = [
            encode(Reading(1, 0.5, 1.0, 2.0, 3.0)),
            b"not json",
            encode(Reading("s-2", 0.5, 4.0, 5.0, 6.0)),
        ]

        server, port = await _line_server(lambda: lines)
        q = ReadingQueue()
        close = await open_sensors(parse_sensors(f"tcp:127.0.0.1:{port}"), q)
        for _ in range(100):
            if q.received == 3:
                break
            await asyncio.sleep(0.02)
        await close()
        server.close()
        return q.drain()

    items = asyncio.run(main())
    assert [type(x) for x in items] == [Reading, Malformed, Reading]
    assert items[2].sensor == "s-2" and "not a JSON object" in items[1].reason
    p = tmp_path / "r.csv"
    p.write_text("sensor,t,x_m,y_m,value\n1,0.5,1.0,2.0,3.0\n2,1.0,nan,2.0,3.0\n")
    rows = list(read_csv_readings(p))
    assert rows[0] == (0.5, Reading(1, 0.5, 1.0, 2.0, 3.0))
    assert isinstance(rows[1][1], Malformed) and "x_m" in rows[1][1].reason


def test_tcp_gateway_that_drops_is_reconnected_and_an_overlong_line_is_reported():
    """A gateway closes after its lines, then serves again: the stream comes back by itself and
    loses none of the second session's lines; a line over 64 KiB is one Malformed item, and the
    lines after it are read."""
    from cropduster.sensors import ingest

    sessions = [
        [encode(Reading(1, 0.5, 1.0, 2.0, 3.0))],
        [
            b"x" * (ingest.TCP_LINE_LIMIT + 10),
            encode(Reading(2, 1.0, 4.0, 5.0, 6.0)),
            encode(Reading(3, 1.5, 4.0, 5.0, 6.0)),
        ],
    ]

    async def main() -> list:
        server, port = await _line_server(lambda: sessions.pop(0) if sessions else [])
        q = ReadingQueue()
        close = await open_sensors(parse_sensors(f"tcp:127.0.0.1:{port}"), q)
        items = []
        for _ in range(200):
            items += q.drain()
            if sum(isinstance(x, Reading) for x in items) == 3:
                break
            await asyncio.sleep(0.02)
        await close()
        server.close()
        return items

    items = asyncio.run(main())
    got = [x.sensor for x in items if isinstance(x, Reading)]
    assert got == [1, 2, 3], items
    bad = [x for x in items if isinstance(x, Malformed)]
    assert bad and "longer than" in bad[0].reason


def test_a_lying_sensor_in_one_reading_batches_does_not_shift_the_others(tmp_path):
    """A line stream drained every tick gives batches of one reading. A sensor whose clock runs
    100 s ahead must be refused as 'future', and the others keep their mission times (an
    offset taken as any batch's median would let the liar alone move every reading 100 s into
    the past, and the estimator would then drop them all as stale)."""
    mission = load_mission(write_mission(tmp_path))
    svc = Service(ServiceConfig(mission=mission, vehicles=("a", "b", "c", "d"), out=tmp_path / "run"))
    o = 1_765_800_000.0  # a Unix-time gateway
    honest = []
    xy = mission.sensors.positions_m
    for k in range(40):
        t = 0.5 * k
        svc.queue.put_data(encode(Reading(k % 5, o + t, *map(float, xy[k % 5]), 0.5)))
        honest += [(r.t, t) for r in svc.ingest(t)]
        if k % 3 == 2:  # registered sensor 9, at its own position, with its clock 100 s ahead
            svc.queue.put_data(encode(Reading(9, o + t + 100.0, *map(float, xy[9]), 0.5)))
            assert len(svc.ingest(t)) == 0
    svc.run.close()
    assert len(honest) == 40 and all(got == want for got, want in honest), honest[-3:]
    rows = readings_rows(tmp_path / "run")
    assert {r["reason"] for r in rows if r["sensor"] == "9"} == {"future"}
    assert svc.validator.clock_refused == {9}


class _SwallowingLink(FakeLink):
    """A link whose pump command ignores one cancel, as 3.11's wait_for does when the ACK lands
    in the same loop turn as the cancel. Records every pump command and the end."""

    async def set_spray(self, rate: float) -> None:
        self.sent.append(rate)
        try:
            await asyncio.sleep(0.05)
        except asyncio.CancelledError:
            pass  # the ACK came with the cancel: returns as if acknowledged
        self.state.spray_rate = rate


@pytest.mark.parametrize("cancel_pumps", [False, True])
def test_the_stops_pump_off_is_the_last_pump_command_even_if_a_cancel_is_swallowed(tmp_path, cancel_pumps):
    mission = load_mission(write_mission(tmp_path))
    links = [_SwallowingLink(k + 1) for k in range(4)]

    async def main() -> None:
        svc, pumps = await pumping_service(mission, links, tmp_path / "run", 0.12)
        await asyncio.sleep(0.01)  # 0.12 in flight
        for d in svc.drones:
            d.set_rate(0.09)  # the last tick's rate, wanted next
        if cancel_pumps:  # a caller that cancels the pump tasks before the stop
            for p in pumps:
                p.cancel()
        await svc.finish()  # fly()'s stop: the pump tasks return by themselves
        await asyncio.wait(pumps)
        assert all(p.done() for p in pumps)
        await asyncio.sleep(0.2)  # a pump task that lived on would have sent 0.09 by now
        svc.run.close()

    asyncio.run(main())
    for link in links:
        assert link.sent[-2:] == [0.0, "land"], link.sent
        assert 0.09 not in link.sent, link.sent
