"""sim/framing.py against pymavlink: the same frame bytes out, the same message back in, for every
scalar-only message of the dialect with random field values; and its fallbacks."""

from __future__ import annotations

import random
import struct

from cropduster.link.codec import FrameParser, new_mavlink
from cropduster.link.codec import mavlink as M
from cropduster_sim import framing

_RANGES = {
    "b": (-128, 127),
    "B": (0, 255),
    "h": (-32768, 32767),
    "H": (0, 65535),
    "i": (-(2**31), 2**31 - 1),
    "I": (0, 2**32 - 1),
    "q": (-(2**63), 2**63 - 1),
    "Q": (0, 2**64 - 1),
}


def _random(cls, rng: random.Random):
    fmt = cls.unpacker.format.lstrip("<")
    codes = dict(zip(cls.ordered_fieldnames, fmt, strict=True))
    vals = []
    for name in cls.fieldnames:
        c = codes[name]
        if c in "fd":
            v = rng.choice([0.0, rng.uniform(-1e6, 1e6)])
            vals.append(struct.unpack("<f", struct.pack("<f", v))[0] if c == "f" else v)
        else:
            lo, hi = _RANGES[c]
            vals.append(rng.choice([0, lo, hi, rng.randint(lo, hi)]))
    return cls(*vals)


class _Sink:
    def __init__(self) -> None:
        self.frames: list[bytes] = []

    def write(self, b: bytes) -> None:
        self.frames.append(bytes(b))


def test_pack_and_decode_match_pymavlink_for_every_scalar_message():
    rng = random.Random(7)
    assert len(framing.SPECS) > 150
    theirs, ours = _Sink(), _Sink()
    a, b = new_mavlink(7, 42, file=theirs), new_mavlink(7, 42, file=ours)
    enc = framing.Encoder(b)
    sent = []
    for spec in framing.SPECS.values():
        for _ in range(3):
            msg = _random(spec.cls, rng)
            a.send(msg)
            enc.send(msg)
            sent.append(msg)
    assert ours.frames == theirs.frames and a.seq == b.seq and a.total_bytes_sent == b.total_bytes_sent
    rx_p, rx_f = new_mavlink(1, 1), new_mavlink(1, 1)
    pyd = [rx_p.decode(bytearray(f)) for f in theirs.frames]  # pymavlink's own decode
    fast = FrameParser(rx_f).feed(b"".join(ours.frames))  # cropduster.link.fastdecode
    assert len(pyd) == len(fast) == len(sent)
    for x, y in zip(pyd, fast, strict=True):
        assert type(x) is type(y) and x.to_dict() == y.to_dict()
        assert (x.get_srcSystem(), x.get_srcComponent(), x.get_seq()) == (
            y.get_srcSystem(),
            y.get_srcComponent(),
            y.get_seq(),
        )
        assert bytes(x.get_msgbuf()) == bytes(y.get_msgbuf()) and x.get_crc() == y.get_crc()
        assert bytes(x.get_payload()) == bytes(y.get_payload())


def test_strings_arrays_and_signed_links_go_through_pymavlink():
    sink = _Sink()
    mav = new_mavlink(1, 1, file=sink)
    text = M.MAVLink_statustext_message(4, b"hello")
    assert framing.pack(text, 0, 1, 1) is None  # a char[] field
    framing.Encoder(mav).send(text)
    got = new_mavlink(2, 2).parse_buffer(sink.frames[0])[0]
    assert got.text == "hello"
    bat = M.MAVLink_battery_status_message(3, 0, 0, 2500, [4000] * 10, 0, 0, -1, 50)
    assert framing.pack(bat, 0, 1, 1) is None  # an array (and a field named "id")
