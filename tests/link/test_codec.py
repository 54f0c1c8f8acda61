"""The MAVLink 2 codec: v2 framing, a parser that survives bad input, signing that resists forgery."""

from __future__ import annotations

import os
import subprocess
import sys

import pytest

from cropduster.link import codec
from cropduster.link.codec import (
    FrameParser,
    SigningConfig,
    mavlink,
    new_mavlink,
    setup_signing,
    signing_key_from_hex,
)

KEY = bytes(range(32))


def _hb(mav) -> bytes:
    return bytes(mavlink.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3).pack(mav))


_V2_OVER_MAVUTIL = """
import os, socket
from cropduster.link import codec
assert "MAVLINK20" not in os.environ, "set at import"
conn = codec.connect("udpin:127.0.0.1:0", source_system=200)
assert isinstance(conn.mav, codec.MAVLink)
peer = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
peer.settimeout(5)
peer.sendto(bytes(codec.mavlink.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3).pack(
    codec.new_mavlink(7, 1))), conn.port.getsockname())
hb = conn.recv_match(type="HEARTBEAT", blocking=True, timeout=5)
assert hb is not None and hb.get_srcSystem() == 7, hb
conn.mav.heartbeat_send(6, 8, 0, 0, 0)
data, _ = peer.recvfrom(512)
assert data[0] == 0xFD, data[:1]
assert "MAVLINK20" not in os.environ, "set by mavutil"
print("ok")
"""


def test_mavlink2_everywhere():
    """The encoder is v2; a mavutil connection made by `connect` (a real UDP socket) decodes
    and sends v2 frames; and no MAVLINK20 is put in the environment (a fresh interpreter)."""
    assert _hb(new_mavlink(1, 1))[0] == 0xFD
    env = {k: v for k, v in os.environ.items() if k not in ("MAVLINK20", "MAVLINK_DIALECT")}
    out = subprocess.run(
        [sys.executable, "-c", _V2_OVER_MAVUTIL], env=env, capture_output=True, text=True, timeout=60
    )
    assert out.returncode == 0 and out.stdout.strip() == "ok", out.stderr[-2000:]


def test_parser_reassembles_frames_split_anywhere():
    tx = new_mavlink(3, 1)
    data = b"".join(_hb(tx) for _ in range(5))
    for cut in range(1, len(data)):
        p = FrameParser(new_mavlink(255, 0))
        got = p.feed(data[:cut]) + p.feed(data[cut:])
        assert [m.get_srcSystem() for m in got] == [3] * 5
        assert p.stats.dropped == 0


def test_parser_counts_garbage_and_finds_frames_behind_false_markers():
    tx = new_mavlink(3, 1)
    good = _hb(tx)
    corrupt = bytearray(good)
    corrupt[12] ^= 0x55
    stream = b"hello" + bytes(corrupt) + b"\xfd\x20" + good + b"\x00\x01" + good
    p = FrameParser(new_mavlink(255, 0))
    got = p.feed(stream)
    assert len(got) == 2
    assert p.stats.bad["garbage"] >= 1 and p.stats.bad["crc"] >= 1
    # a plausible header (ENCAPSULATED_DATA, id 131, 255 bytes) claiming more bytes than ever
    # arrive waits for them, and is given up on by resync()
    p2 = FrameParser(new_mavlink(255, 0))
    assert p2.feed(b"\xfe\xff\x00\x00\x00\x83" + good) == []
    assert p2.pending > 0
    assert len(p2.resync()) == 1


def test_unknown_message_id_is_skipped_as_garbage_not_raised():
    """A frame of an id outside the dialect has no CRC extra to verify it: it is garbage."""
    b = bytearray(_hb(new_mavlink(3, 1)))
    b[7:10] = bytes([0x60, 0xEA, 0x00])
    p = FrameParser(new_mavlink(255, 0))
    assert p.feed(bytes(b)) == []
    assert p.stats.bad["garbage"] >= 1 and p.stats.frames == 0


def _signed_pair(key_tx=KEY, key_rx=KEY):
    tx, rx = new_mavlink(255, 190), new_mavlink(1, 1)
    setup_signing(tx, SigningConfig(key_tx))
    setup_signing(rx, SigningConfig(key_rx))
    return tx, rx


def test_signing_accepts_right_key_rejects_wrong_unsigned_and_replay():
    tx, rx = _signed_pair()
    p = FrameParser(rx)
    f = _hb(tx)
    assert len(p.feed(f)) == 1
    assert p.feed(f) == []  # replay
    assert p.feed(_hb(new_mavlink(255, 190))) == []  # unsigned
    bad_tx, _ = _signed_pair(key_tx=bytes(32))
    assert p.feed(_hb(bad_tx)) == []
    assert p.stats.bad["signature"] == 3
    assert len(p.feed(_hb(tx))) == 1


def test_a_forged_future_timestamp_cannot_lock_out_the_genuine_sender():
    """pymavlink's stock check records the timestamp before checking the signature."""
    tx, rx = _signed_pair()
    forger = new_mavlink(255, 190)
    setup_signing(forger, SigningConfig(bytes(32)))
    forger.signing.timestamp = tx.signing.timestamp + 10**9  # far in the future
    p = FrameParser(rx)
    assert len(p.feed(_hb(tx))) == 1
    assert p.feed(_hb(forger)) == []
    assert len(p.feed(_hb(tx))) == 1  # still accepted
    # (no assertion on pymavlink's stock class: whether its upstream bug still exists is not
    # this project's behaviour, and a fixed pymavlink must not fail our suite)


@pytest.mark.parametrize("text", ["zz" * 32, "00" * 31, "", "0" * 63])
def test_bad_signing_keys_are_named(text):
    with pytest.raises(ValueError, match="signing_key"):
        signing_key_from_hex(text)
    assert signing_key_from_hex("ab" * 32) == b"\xab" * 32


def test_bad_ids_rejected():
    with pytest.raises(ValueError, match="system_id"):
        new_mavlink(256, 1)


def _count_decodes(p: FrameParser) -> list[int]:
    """Wrap the parser's pymavlink decoder (the slow, per-frame path): sizes of what it was given."""
    sizes: list[int] = []
    inner = p.mav.decode

    def decode(buf):
        sizes.append(len(buf))
        return inner(buf)

    p.mav.decode = decode
    return sizes


@pytest.mark.parametrize("pattern", [b"\xfe", b"\xfd", b"\xfd\x00\x00"])
def test_runs_of_start_markers_never_reach_the_frame_decoder(pattern):
    """Each 0xFE of a run looks like a MAVLink 1 start; decoding a full frame at each would cost
    262 bytes per input byte. Garbage must cost O(bytes): the decoder sees each
    input byte at most once, in frames that do not overlap, and the first frame after the run is
    decoded."""
    p = FrameParser(new_mavlink(255, 0))
    sizes = _count_decodes(p)
    good = _hb(new_mavlink(3, 1))
    got = []
    for _ in range(8):
        got += p.feed(pattern * 4000)
    got += p.feed(good + good)
    assert sum(sizes) <= 2 * len(good)
    assert [m.get_srcSystem() for m in got] == [3, 3]


def test_a_false_marker_with_an_unknown_id_does_not_swallow_the_frames_behind_it():
    """A false start whose header names an unknown message id must not consume its claimed
    length, good frames included. Junk before every frame;
    every frame must come out, with no stale-partial timer (resync) needed."""
    import random

    rnd = random.Random(5)
    tx = new_mavlink(3, 1)
    stream = bytearray()
    n = 2000
    for i in range(n):
        stream += rnd.randbytes(rnd.randrange(0, 40))
        stream += bytes(mavlink.MAVLink_heartbeat_message(6, 8, 0, i % 256, 0, 3).pack(tx))
    stream += bytes(300)  # completes any partial candidate at the end
    p = FrameParser(new_mavlink(255, 0))
    got = [m for i in range(0, len(stream), 4096) for m in p.feed(bytes(stream[i : i + 4096]))]
    hbs = [m for m in got if m.get_type() == "HEARTBEAT" and m.get_srcSystem() == 3]
    assert len(hbs) == n
    assert [m.custom_mode for m in hbs] == [i % 256 for i in range(n)]
    # and a header naming an unknown id right before a frame: the frame is decoded at once
    p = FrameParser(new_mavlink(255, 0))
    assert len(p.feed(b"\xfd\x20\x00\x00\x00\x00\x00\x60\xea\x00" + _hb(tx))) == 1
    assert p.pending == 0


def test_x25_crc_matches_pymavlink():
    from pymavlink.generator.mavcrc import x25crc

    rnd = os.urandom(600)
    for n in (0, 1, 2, 17, 280, 600):
        assert codec.x25_crc(rnd[:n]) == x25crc(rnd[:n]).crc


def test_signing_key_file_is_read_bounded():
    """A key file that never ends (/dev/zero) is refused after a bounded read, not read forever."""
    with pytest.raises(ValueError, match="signing_key_file"):
        codec.signing_key_from_file("/dev/zero")


def test_commands_results_and_messages_are_named_with_their_numbers():
    M = mavlink
    assert codec.command_name(M.MAV_CMD_DO_SET_SERVO) == "MAV_CMD_DO_SET_SERVO (183)"
    assert codec.command_name(M.MAV_CMD_NAV_TAKEOFF) == "MAV_CMD_NAV_TAKEOFF (22)"
    assert codec.result_name(M.MAV_RESULT_FAILED) == "MAV_RESULT_FAILED (4)"
    assert codec.result_name(M.MAV_RESULT_ACCEPTED) == "MAV_RESULT_ACCEPTED (0)"
    assert codec.message_name(M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT) == "GLOBAL_POSITION_INT (33)"
    # values the dialect does not define keep their number, and say which enum they were read as
    assert codec.command_name(65000) == "MAV_CMD 65000"
    assert codec.result_name(99) == "MAV_RESULT 99"
    assert codec.message_name(99999) == "message 99999"
    assert codec.enum_name("NO_SUCH_ENUM", 1) == "NO_SUCH_ENUM 1"
