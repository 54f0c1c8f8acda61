"""Hostile input and MAVLink 2 signing, over real sockets: nothing crashes or stalls the emulator."""

from __future__ import annotations

import os
import socket
import time

import pytest

from cropduster.link.codec import mavlink as M
from cropduster.link.codec import new_mavlink
from cropduster_sim.emulator import EmulatorConfig, EmulatorThread
from cropduster_sim.testing import Gcs, take_off, wait_for

SPEEDUP = 20.0

KEY = bytes(range(32))


def frames(n: int = 20) -> list[bytes]:
    """Valid MAVLink 2 frames (heartbeats and commands) from a fresh encoder."""
    mav = new_mavlink(255, 190)
    out = []
    for i in range(n):
        msg = (
            M.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3)
            if i % 2
            else M.MAVLink_command_long_message(1, 0, 31337, 0, i, 0, 0, 0, 0, 0, 0)
        )
        out.append(bytes(msg.pack(mav)))
        mav.seq = (mav.seq + 1) % 256
    return out


def hostile_bytes(rng) -> bytes:
    """Random bytes salted with start markers, truncated frames, bit flips and unknown ids."""
    parts = [rng.integers(0, 256, 4000, dtype="uint8").tobytes()]
    noise = bytearray(rng.integers(0, 256, 3000, dtype="uint8").tobytes())
    for i in rng.integers(0, len(noise), 200):
        noise[i] = 0xFD  # false MAVLink 2 start markers with random lengths behind them
    parts.append(bytes(noise))
    for f in frames(40):
        kind = rng.integers(0, 4)
        if kind == 0:
            parts.append(f[: rng.integers(1, len(f))])  # truncated
        elif kind == 1:
            b = bytearray(f)
            b[rng.integers(10, len(b))] ^= 1 << int(rng.integers(0, 8))  # one bit flipped
            parts.append(bytes(b))
        elif kind == 2:
            b = bytearray(f)
            b[7], b[8], b[9] = 0x60, 0xEA, 0x00  # message id 60000: not in any dialect
            parts.append(bytes(b))
        else:
            parts.append(b"\xfe" + f[1:])  # a v2 frame behind a v1 marker
    parts.append(bytes([0xFD, 0xFF]))  # a start marker claiming 255 bytes, then silence
    return b"".join(parts)


@pytest.fixture
def emu_thread(request):
    kw = getattr(request, "param", {})
    th = EmulatorThread(EmulatorConfig(vehicles=1, base_port=0, speedup=SPEEDUP, **kw))
    th.start()
    yield th
    th.stop()


def test_garbage_then_a_normal_session_on_the_same_connection(emu_thread, rng):
    th = emu_thread
    g = Gcs(th.addresses[0][1])
    try:
        assert g.wait_heartbeat() is not None
        junk = hostile_bytes(rng)
        for i in range(0, len(junk), 512):
            g.conn.write(junk[i : i + 512])
        # a raw client that sends half a frame and vanishes
        s = socket.create_connection(th.addresses[0])
        s.sendall(frames(1)[0][:7])
        s.close()
        # the same connection still flies the full sequence
        take_off(g, 5.0)
        assert g.set_mode(9) == M.MAV_RESULT_ACCEPTED
        assert g.wait("HEARTBEAT", lambda m: not m.base_mode & 128, timeout=10) is not None
        stats = th.emu.stats()
        assert stats.get("parse:garbage", 0) > 0
        assert stats.get("parse:crc", 0) > 0
        # frames of unknown ids cannot be CRC-checked: skipped as garbage (counted above)
        assert th.emu.errors == []
    finally:
        g.close()


def test_flood_of_random_bytes_does_not_stall_other_clients(emu_thread, rng):
    th = emu_thread
    good = Gcs(th.addresses[0][1])
    s = socket.create_connection(th.addresses[0])
    try:
        assert good.wait_heartbeat() is not None
        for _ in range(40):
            s.sendall(os.urandom(8192))
        # the well-behaved client keeps getting heartbeats and ACKs meanwhile
        assert good.command(M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_AUTOPILOT_VERSION) == 0
        assert good.recv("HEARTBEAT", timeout=2) is not None
    finally:
        s.close()
        good.close()
    assert th.emu.errors == []


@pytest.mark.parametrize("emu_thread", [{"signing_key": KEY}], indirect=True)
def test_signing(emu_thread):
    th = emu_thread
    right = Gcs(th.addresses[0][1])
    right.conn.setup_signing(KEY, sign_outgoing=True)
    unsigned = Gcs(th.addresses[0][1], source_system=254)
    wrong = Gcs(th.addresses[0][1], source_system=253)
    wrong.conn.setup_signing(bytes(32), sign_outgoing=True)
    try:
        for g in (right, unsigned):
            assert g.wait_heartbeat() is not None
        # outgoing frames are signed, and verify with the right key only
        assert unsigned.mav.signing.sig_count > 0
        assert right.mav.signing.goodsig_count > 0
        assert wrong.wait_heartbeat(timeout=0.5) is None  # its key rejects the vehicle's frames
        assert wrong.mav.signing.badsig_count > 0
        wrong.conn.target_system, wrong.conn.target_component = 1, 0
        # the right key is obeyed
        assert right.command(M.MAV_CMD_DO_SET_SERVO, 11, 1600) == M.MAV_RESULT_ACCEPTED
        v = th.vehicles[0]
        assert v.servo[11] == 1600
        # unsigned and wrongly signed commands are ignored: no ACK, no effect, counted
        assert unsigned.command(M.MAV_CMD_DO_SET_SERVO, 11, 1100, timeout=0.5) is None
        assert wrong.command(M.MAV_CMD_DO_SET_SERVO, 11, 1200, timeout=0.5) is None
        assert v.servo[11] == 1600
        stats = th.emu.stats()
        assert stats["signing:reject_unsigned"] >= 1 and stats["signing:badsig"] >= 1
        # replay: a captured signed frame sent again (same or another connection) is ignored
        msg = M.MAVLink_command_long_message(1, 0, M.MAV_CMD_DO_SET_SERVO, 0, 11, 1700, 0, 0, 0, 0, 0)
        captured = bytes(msg.pack(right.mav))
        right.conn.write(captured)
        assert right.recv("COMMAND_ACK", cond=lambda m: m.command == 183) is not None
        assert v.servo[11] == 1700
        assert right.command(M.MAV_CMD_DO_SET_SERVO, 11, 1300) == M.MAV_RESULT_ACCEPTED
        base = th.call(th.emu.stats)["signing:badsig"]
        right.conn.write(captured)
        unsigned.conn.write(captured)  # replayed by an eavesdropper on another connection
        # both replays have been processed (and rejected) once both are counted ...
        wait_for(lambda: th.call(th.emu.stats)["signing:badsig"] >= base + 2, 10, "replays")
        # ... and a signed command sent after the replay on the same connection is ACKed
        # (frames of one connection are handled in order): only then look at the servo
        assert right.command(M.MAV_CMD_DO_SET_SERVO, 12, 1450) == M.MAV_RESULT_ACCEPTED
        assert th.call(lambda: v.servo[11]) == 1300
        # the signed client still works afterwards
        assert right.command(M.MAV_CMD_DO_SET_SERVO, 11, 1400) == M.MAV_RESULT_ACCEPTED
    finally:
        for g in (right, unsigned, wrong):
            g.close()


@pytest.mark.parametrize("emu_thread", [{"drop": 0.3, "latency_ms": 600.0}], indirect=True)
def test_drop_and_latency(emu_thread):
    """--drop loses frames both ways (counted); --latency-ms delays every frame each way, in
    simulated ms (wall delay = L / speedup)."""
    th = emu_thread
    g = Gcs(th.addresses[0][1])
    try:
        assert g.wait_heartbeat() is not None
        # round trips take at least twice the one-way latency; some are lost, so retry
        acked = 0
        for _ in range(20):
            t0 = time.monotonic()
            r = g.command(M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_AUTOPILOT_VERSION, timeout=0.3)
            if r is not None:
                acked += 1
                assert time.monotonic() - t0 >= 0.9 * 2 * 0.600 / SPEEDUP  # 2 x 30 ms wall
        assert 0 < acked < 20
        stats = th.emu.stats()
        assert stats.get("dropped_in", 0) > 0 and stats.get("dropped_out", 0) > 0
    finally:
        g.close()


class _BadWorld:
    """A world whose update raises every ``every``-th call (every=1: always)."""

    def __init__(self, every: int) -> None:
        self.every, self.n = every, 0

    def update(self, t: float) -> None:
        self.n += 1
        if self.n % self.every == 0:
            raise ValueError("world blew up")


def test_an_exception_in_a_tick_stage_never_freezes_the_emulator(tmp_path):
    cfg = EmulatorConfig(base_port=0, speedup=SPEEDUP, log_dir=tmp_path)
    with EmulatorThread(cfg, lambda emu: _BadWorld(1)) as th:
        g = Gcs(th.addresses[0][1])
        try:
            # heartbeats keep coming and commands are answered although every world step fails
            for _ in range(3):
                assert g.recv("HEARTBEAT", timeout=5) is not None
            assert g.command(M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_AUTOPILOT_VERSION) == 0
            counts = th.call(lambda: dict(th.emu.error_counts))
            assert counts["world"] >= 3
            assert len(th.call(lambda: list(th.emu.errors))) <= 100  # bounded
        finally:
            g.close()
    assert (tmp_path / "stats.json").exists()


def test_stop_closes_servers_and_flushes_the_log_after_the_tick_task_died(tmp_path):
    import asyncio
    import json

    from cropduster_sim.emulator import Emulator

    async def main() -> tuple[bool, bool]:
        emu = Emulator(EmulatorConfig(base_port=0, speedup=SPEEDUP, log_dir=tmp_path))

        def broken_step() -> None:
            raise RuntimeError("tick bug")

        emu.step = broken_step  # a bug past the stage guards kills the tick task
        await emu.start()
        await asyncio.wait_for(emu.failed.wait(), 5)
        await emu.stop()  # must not raise
        port = emu.addresses[0][1]
        return any(s.server.is_serving() for s in emu._servers), port

    serving, port = asyncio.run(main())
    assert not serving
    with pytest.raises(OSError):  # nothing listens any more
        socket.create_connection(("127.0.0.1", port), timeout=1).close()
    stats = json.loads((tmp_path / "stats.json").read_text())
    assert any("tick bug" in e for e in stats["errors"])


def test_failed_start_leaks_no_listening_socket():
    import asyncio

    from cropduster_sim.emulator import Emulator

    busy = socket.socket()
    busy.bind(("127.0.0.1", 0))
    busy.listen()
    port = busy.getsockname()[1]
    try:
        # vehicle 0 gets base_port - 10 (free, ephemeral neighbourhood unknown: pick the busy
        # port for vehicle 1 so vehicle 0 opens first, then the start fails)
        emu = Emulator(EmulatorConfig(vehicles=2, base_port=port - 10, second_port=False))

        async def main() -> None:
            with pytest.raises(OSError):
                await emu.start()

        asyncio.run(main())
        assert emu._servers and not any(s.server.is_serving() for s in emu._servers)
        with pytest.raises(OSError):
            socket.create_connection(("127.0.0.1", port - 10), timeout=1).close()
    finally:
        busy.close()


def test_counters_survive_disconnect_and_tlogs_close_per_connection(tmp_path):
    cfg = EmulatorConfig(base_port=0, speedup=SPEEDUP, log_dir=tmp_path)
    with EmulatorThread(cfg) as th:
        port = th.addresses[0][1]
        for _ in range(3):
            s = socket.create_connection(("127.0.0.1", port))
            s.sendall(frames(4)[1] + b"\xfd\x09garbage" + bytes(range(256)))
            wait_for(lambda: th.call(lambda: len(th.emu.channels)) == 1, 5, "client attached")
            wait_for(
                lambda: any(k.startswith("parse:") for k in th.call(th.emu.stats)), 5, "bad bytes counted"
            )
            s.close()
            wait_for(lambda: th.call(lambda: len(th.emu.channels)) == 0, 5, "client gone")
        stats = th.call(th.emu.stats)
        assert sum(n for k, n in stats.items() if k.startswith("parse:")) >= 3  # all 3 kept
        assert th.call(lambda: len(th.emu.log._tlogs)) == 0  # no fd per past client
    # named by system id, clients counted from 1 per vehicle
    assert sorted(p.name for p in tmp_path.glob("*.tlog")) == ["v1-c1.tlog", "v1-c2.tlog", "v1-c3.tlog"]


def test_a_megabyte_of_0xfe_is_parsed_in_slices_while_others_are_answered(emu_thread, monkeypatch):
    """A megabyte of 0xFE from one client must not delay another client's PARAM_REQUEST_READ:
    a client's bytes are parsed RX_SLICE at a time, one slice per loop callback, and its reading
    pauses meanwhile, so no client holds the shared loop for more than one slice."""
    from cropduster.link.codec import FrameParser
    from cropduster_sim.tcp import RX_SLICE

    fed: list[int] = []
    feed = FrameParser.feed
    monkeypatch.setattr(FrameParser, "feed", lambda self, data: fed.append(len(data)) or feed(self, data))
    th = emu_thread
    good = Gcs(th.addresses[0][1])
    s = socket.create_connection(th.addresses[0])
    try:
        assert good.wait_heartbeat() is not None
        s.sendall(b"\xfe" * 2**20)
        good.mav.param_request_read_send(1, 1, b"WPNAV_SPEED", -1)
        m = good.recv("PARAM_VALUE", timeout=10)
        assert m is not None and m.param_id == "WPNAV_SPEED"
        wait_for(lambda: sum(fed) >= 2**20, 20, "the hostile megabyte parsed")
        assert max(fed) <= RX_SLICE
    finally:
        s.close()
        good.close()
    assert th.emu.errors == []


def test_names_a_client_invents_cannot_grow_the_counters():
    """stats.ignored is keyed on client input ("param_read:" + name, "param_set:", "command:N"):
    200 000 PARAM_REQUEST_READ with random names must not grow it for the life of the process.
    The table of examples is capped; the totals by kind stay exact."""
    import random

    from cropduster_sim.counters import MAX_EXAMPLES
    from cropduster_sim.testing import Direct

    d = Direct()
    rnd = random.Random(3)
    n = 3 * MAX_EXAMPLES
    unknown = [c for c in range(30000, 65536) if c not in d.v._commands][:n]
    for i in range(n):
        name = "".join(rnd.choice("ABCDEFGHIJKLMNOPQRSTUVWXYZ_") for _ in range(14)).encode()
        d.deliver(M.MAVLink_param_request_read_message(1, 1, name, -1))
        d.deliver(M.MAVLink_param_set_message(1, 1, name, 1.0, 9))
        d.deliver(M.MAVLink_command_long_message(1, 1, unknown[i], 0, 0, 0, 0, 0, 0, 0, 0))
    ignored = d.v.stats.ignored
    assert len(ignored) <= MAX_EXAMPLES + 3  # the examples, and one overflow key per kind
    kinds = ignored.by_kind()
    assert kinds["param_read"] == kinds["param_set"] == kinds["command"] == n
    assert ignored["param_read:*"] > 0


@pytest.mark.parametrize("as_int", [False, True])
def test_do_set_home_at_altitude_1e30_is_denied_as_sitl(as_int):
    """ArduCopter 4.7 SITL answers DO_SET_HOME with altitude 1e30 DENIED (MAV_RESULT 2), as
    COMMAND_INT or COMMAND_LONG, and home is unchanged (so HOME_POSITION and
    GLOBAL_POSITION_INT can still be packed)."""
    from cropduster_sim.testing import Direct

    d = Direct()
    d.fly(5.0)
    home = d.v.home
    lat, lon = -35.36, 149.16
    if as_int:
        n = len(d.ch.out)
        d.deliver(
            M.MAVLink_command_int_message(
                1,
                1,
                M.MAV_FRAME_GLOBAL,
                M.MAV_CMD_DO_SET_HOME,
                0,
                0,
                0,
                0,
                0,
                0,
                int(lat * 1e7),
                int(lon * 1e7),
                1e30,
            )
        )
        result = [a.result for a in d.ch.out[n:] if a.get_type() == "COMMAND_ACK"][-1]
    else:
        result = d.command(M.MAV_CMD_DO_SET_HOME, 0, 0, 0, 0, lat, lon, 1e30)
    assert result == M.MAV_RESULT_DENIED == 2  # SITL's figure
    assert d.v.home == home
    for mid in (M.MAVLINK_MSG_ID_HOME_POSITION, M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT):
        d.v.build(mid).pack(new_mavlink(1, 1))  # still representable


def test_one_message_that_cannot_be_packed_does_not_starve_the_others():
    """A message that cannot be packed must not abort emit() for the client: a home far outside
    int32 millimetres (set behind the command checks) breaks HOME_POSITION and
    GLOBAL_POSITION_INT; every other stream still goes out."""
    from cropduster.geo import GeoOrigin
    from cropduster_sim.testing import Direct, RecordingChannel

    class Packing(RecordingChannel):  # packs every message, as a TCP client's encoder does
        def send(self, msg: object) -> None:
            msg.pack(new_mavlink(1, 1))
            super().send(msg)

    d = Direct()
    d.v.detach(d.ch)
    d.ch = Packing()
    d.v.attach(d.ch)
    d.run(2.0)
    h = d.v.home
    d.v.home = GeoOrigin(h.lat_deg, h.lon_deg, 1e30)
    ids = (
        M.MAVLINK_MSG_ID_HOME_POSITION,
        M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT,
        M.MAVLINK_MSG_ID_ATTITUDE,
        M.MAVLINK_MSG_ID_LOCAL_POSITION_NED,
        M.MAVLINK_MSG_ID_VFR_HUD,
    )
    for mid in ids:
        d.ch.streams[mid] = [0.25, d.v.t]
    d.ch.out.clear()
    d.v.emit(d.ch)
    sent = {m.get_type() for m in d.ch.out}
    assert {"ATTITUDE", "LOCAL_POSITION_NED", "VFR_HUD"} <= sent
    errors = d.v.stats.errors
    assert sum(n for k, n in errors.items() if k.startswith("emit:")) >= 1
