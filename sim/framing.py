"""The emulator's hot MAVLink 2 send path without pymavlink's pure-Python CRC and field loops:
packing of unsigned frames of messages with only scalar fields, byte-for-byte what pymavlink
produces. Anything else (signing, arrays, strings) goes through pymavlink unchanged. (Received
frames are decoded by cropduster.link.codec.FrameParser, whose fast path is
cropduster.link.fastdecode.)

pymavlink computes the X.25 CRC byte by byte in Python; at tens of drones this was a fifth of the
emulator's CPU. The CRC here is cropduster.link.codec.x25_crc (C speed).
"""

from __future__ import annotations

import struct

from cropduster.link.codec import mavlink as M
from cropduster.link.codec import x25_crc

_HEADER = struct.Struct("<BBBBBBBHB")  # MAVLink 2: magic, len, incompat, compat, seq, sys, comp, id
_CRC = struct.Struct("<H")
_V2 = 0xFD


class _Spec:
    """What packing one message class needs, computed once."""

    __slots__ = ("cls", "names", "unpacker", "crc_extra", "mid")

    def __init__(self, cls) -> None:
        self.cls = cls
        self.names = tuple(cls.ordered_fieldnames)
        self.unpacker = cls.unpacker
        self.crc_extra = bytes([cls.crc_extra])
        self.mid = cls.id


def _scalar_only(cls) -> bool:
    return (
        not any(cls.array_lengths) and "char" not in cls.fieldtypes and sum(cls.lengths) == len(cls.lengths)
    )


SPECS: dict[int, _Spec] = {mid: _Spec(cls) for mid, cls in M.mavlink_map.items() if _scalar_only(cls)}
_BY_CLASS = {spec.cls: spec for spec in SPECS.values()}  # (a field named "id" hides msg.id)


def pack(msg, seq: int, system: int, component: int) -> bytes | None:
    """The unsigned MAVLink 2 frame of ``msg`` (as pymavlink's ``msg.pack``), or None when
    this message needs pymavlink (arrays, strings)."""
    spec = _BY_CLASS.get(type(msg))
    if spec is None:
        return None
    payload = spec.unpacker.pack(*[getattr(msg, f) for f in spec.names])
    payload = payload.rstrip(b"\0") or payload[:1]  # MAVLink 2 trims trailing zeros
    mid = spec.mid
    frame = _HEADER.pack(_V2, len(payload), 0, 0, seq, system, component, mid & 0xFFFF, mid >> 16) + payload
    return frame + _CRC.pack(x25_crc(frame[1:] + spec.crc_extra))


class Encoder:
    """``mav.send`` for an unsigned link, at C speed where ``pack`` can; ``mav.file.write``
    gets the frame, ``mav.seq`` and the totals advance exactly as pymavlink's own send."""

    def __init__(self, mav: M.MAVLink) -> None:
        self.mav = mav

    def send(self, msg) -> None:
        mav = self.mav
        if mav.signing.sign_outgoing:
            mav.send(msg)
            return
        buf = pack(msg, mav.seq, mav.srcSystem, mav.srcComponent)
        if buf is None:
            mav.send(msg)
            return
        mav.file.write(buf)
        mav.seq = (mav.seq + 1) % 256
        mav.total_packets_sent += 1
        mav.total_bytes_sent += len(buf)
