"""The fast decoder against pymavlink's own decode (cropduster.link.fastdecode): for every message
type without arrays, random field values, MAVLink 2 (trimmed payloads) and MAVLink 1 frames, the frame parser
hands out objects equal to pymavlink's in class and state; signed frames and a keyed link keep
pymavlink's path, so its signature checks hold."""

from __future__ import annotations

import struct

from hypothesis import given, settings
from hypothesis import strategies as st

from cropduster.link.codec import FrameParser, MAVLink, mavlink, new_mavlink, x25_crc
from cropduster.link.fastdecode import _codes, eligible, fast_decode, layout

TYPES = sorted(mid for mid in mavlink.mavlink_map if eligible(mid))

_INT = {"b": (-128, 127), "B": (0, 255), "h": (-(2**15), 2**15 - 1), "H": (0, 2**16 - 1)}
_INT |= {"i": (-(2**31), 2**31 - 1), "I": (0, 2**32 - 1), "q": (-(2**63), 2**63 - 1), "Q": (0, 2**64 - 1)}


def _field(code: str) -> st.SearchStrategy:
    """Values a wire item of struct code `code` can carry (floats as float32 round-trips)."""
    if code.endswith("s"):
        n = int(code[:-1] or 1)
        return st.binary(max_size=n).map(lambda b: b.rstrip(b"\x00"))
    if code in ("f", "d"):
        f = st.floats(allow_nan=False, width=32 if code == "f" else 64)
        return f
    lo, hi = _INT[code]
    return st.integers(lo, hi) | st.sampled_from([0, lo, hi])


@st.composite
def _message(draw: st.DrawFn) -> object:
    mid = draw(st.sampled_from(TYPES))
    cls = mavlink.mavlink_map[mid]
    codes = _codes(cls.unpacker.format.lstrip("<"))
    return cls(*[draw(_field(codes[k])) for k in cls.orders])


def _same(a: object, b: object) -> bool:
    da, db = dict(a.__dict__), dict(b.__dict__)
    ha, hb = da.pop("_header"), db.pop("_header")
    return type(a) is type(b) and da == db and vars(ha) == vars(hb)


def _v1_frame(m: object, seq: int, sysid: int, compid: int) -> bytes:
    """A MAVLink 1 frame of `m` (untrimmed payload), built from the wire format by hand."""
    cls = type(m)
    payload = m.pack(new_mavlink(sysid, compid))[10:-2]  # v2 payload, trimmed
    payload += bytes(cls.unpacker.size - len(payload))
    body = bytes([len(payload), seq, sysid, compid, cls.id]) + payload
    crc = x25_crc(bytearray(body) + bytes([cls.crc_extra]))
    return b"\xfe" + body + struct.pack("<H", crc)


def test_every_type_without_arrays_decodes_as_pymavlink_with_the_installed_version():
    """The first-frame check admitted every type without arrays (a pymavlink that decodes one
    differently would leave it to pymavlink, and this names it); the rest are pymavlink's."""
    assert len(TYPES) > 200
    assert [mid for mid in TYPES if layout(mid) is None] == []
    assert layout(mavlink.MAVLINK_MSG_ID_BATTERY_STATUS) is None  # an array field
    assert layout(1 << 23) is None  # no such message


@settings(max_examples=300, deadline=None)
@given(
    msgs=st.lists(_message(), min_size=1, max_size=12),
    sysid=st.integers(1, 255),
    compid=st.integers(0, 255),
    v1=st.booleans(),
)
def test_the_parser_decodes_the_table_types_as_pymavlink_does(msgs, sysid, compid, v1):
    tx = new_mavlink(sysid, compid)
    old = [v1 and type(m).id < 256 for m in msgs]  # MAVLink 1 carries 8-bit ids only
    frames = [
        _v1_frame(m, k % 256, sysid, compid) if o else m.pack(tx)
        for k, (m, o) in enumerate(zip(msgs, old, strict=True))
    ]
    heads = [6 if o else 10 for o in old]
    assert all(
        fast_decode(bytearray(f), type(m).id, h, f[1]) for f, m, h in zip(frames, msgs, heads, strict=True)
    )
    got = FrameParser(new_mavlink(255, 0)).feed(b"".join(frames))
    ref = [MAVLink(None).decode(bytearray(f)) for f in frames]
    assert len(got) == len(ref)
    for g, r in zip(got, ref, strict=True):
        assert _same(g, r), (g, r)
        assert g.get_msgbuf() == r.get_msgbuf() and g.get_srcSystem() == sysid


def test_signed_frames_and_keyed_links_keep_pymavlinks_signature_check():
    """A frame with the signed flag is never fast-decoded; on a link with a key an unsigned
    frame of a table type is refused (pymavlink's check), a correctly signed one accepted."""
    key = bytes(range(32))
    tx = new_mavlink(1, 1)
    tx.signing.secret_key, tx.signing.link_id, tx.signing.sign_outgoing = key, 0, True
    tx.signing.timestamp = 10**12
    hb = mavlink.MAVLink_heartbeat_message(2, 3, 81, 4, 3, 3)
    signed = bytearray(hb.pack(tx))
    assert signed[2] & mavlink.MAVLINK_IFLAG_SIGNED
    unsigned = mavlink.MAVLink_heartbeat_message(2, 3, 81, 4, 3, 3).pack(new_mavlink(1, 1))
    rx = new_mavlink(255, 0)
    rx.signing.secret_key = key
    parser = FrameParser(rx)
    got = parser.feed(bytes(signed) + unsigned)
    assert [m.get_type() for m in got] == ["HEARTBEAT"] and got[0]._signed
    assert parser.stats.frames == 1 and sum(parser.stats.bad.values()) == 1
    assert fast_decode(bytearray(unsigned), 0, 10, unsigned[1]) is not None  # a table type
