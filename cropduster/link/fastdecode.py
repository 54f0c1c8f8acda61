"""MAVLink frames decoded without pymavlink's generic path, into the objects it would build.

pymavlink's ``MAVLink.decode`` parses the header again, recomputes the CRC that
cropduster.link.codec.FrameParser has verified already, walks the fields generically and runs the
message's ``__init__``: 15-30 us a frame, at 20 Hz of SERVO_OUTPUT_RAW and of positions per
drone most of a planner's input, and of the emulator's (its drones' setpoints). Here each message
type without array fields (a char[] is one field) has its field order and string fields worked
out once, on its first frame, and checked then against pymavlink's own decode of a sample frame
(a type that differs, under another pymavlink version, stays with pymavlink). An unsigned frame of
such a type then becomes an object of the same class with the same ``__dict__`` (fields, header,
``_msgbuf``, ``_payload``, ``_crc``), filled from a template instance. Signed frames, keyed links
and types with arrays always go through pymavlink, which checks signatures
(tests/link/test_link_fastdecode.py holds the two equal).
"""

from __future__ import annotations

import operator
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink

__all__ = ["eligible", "fast_decode", "layout"]


@dataclass(frozen=True)
class _Layout:
    """One type's wire layout and the template of its decoded object."""

    cls: Any
    size: int  # the full payload (MAVLink 2 trims trailing zeros)
    unpack: Any
    pick: Callable[[tuple[Any, ...]], tuple[Any, ...]]  # wire items -> the fields, in order
    names: tuple[str, ...]  # the fields, in their order
    strings: tuple[tuple[int, str, str], ...]  # char[] fields: position, name, its raw key
    template: dict[str, Any]  # an instance's __dict__: what no frame changes


def _codes(fmt: str) -> list[str]:
    """A struct format's items, each code with its count ("10s", "f")."""
    out, num = [], ""
    for c in fmt:
        if c.isdigit():
            num += c
            continue
        out.append(num + c)
        num = ""
    return out


def _layout(mid: int) -> _Layout:
    """The layout of an `eligible` type (a char[] is one bytes field)."""
    cls = mavlink.mavlink_map[mid]
    codes = _codes(cls.unpacker.format.lstrip("<"))  # in wire order
    order = tuple(cls.orders)
    names = tuple(cls.fieldnames)
    text = [i for i, k in enumerate(order) if codes[k].endswith("s")]
    blank = [b"" if i in text else 0 for i in range(len(order))]
    template = dict(cls(*blank).__dict__)
    pick = operator.itemgetter(*order) if len(order) > 1 else (lambda t: (t[order[0]],))
    strings = tuple((i, names[i], f"_{names[i]}_raw") for i in text)
    return _Layout(cls, cls.unpacker.size, cls.unpacker.unpack, pick, names, strings, template)


def _decode(lay: _Layout, frame: bytearray, mid: int, head: int, mlen: int) -> Any:
    payload = bytes(frame[head : head + mlen])
    if mlen < lay.size:
        payload += bytes(lay.size - mlen)
    elif mlen > lay.size:
        payload = payload[: lay.size]
    t = lay.unpack(payload)
    d = lay.template.copy()
    if head == 10:
        d["_header"] = mavlink.MAVLink_header(mid, frame[2], frame[3], mlen, frame[4], frame[5], frame[6])
    else:
        d["_header"] = mavlink.MAVLink_header(mid, 0, 0, mlen, frame[2], frame[3], frame[4])
    d["_payload"] = frame[6:-2]
    d["_msgbuf"] = frame
    d["_crc"] = frame[-2] | frame[-1] << 8
    vals = lay.pick(t)
    d.update(zip(lay.names, vals, strict=True))
    for i, name, raw in lay.strings:  # as the generated __init__ keeps a char[]: raw, and as text
        v = vals[i].rstrip(b"\x00")
        d[raw] = v
        d[name] = v.split(b"\x00", 1)[0].decode("ascii", errors="replace")
    m = object.__new__(lay.cls)
    m.__dict__ = d
    return m


def _same(a: Any, b: Any) -> bool:
    """Whether two decoded messages are the same object state."""
    da, db = dict(a.__dict__), dict(b.__dict__)
    ha, hb = da.pop("_header"), db.pop("_header")
    return type(a) is type(b) and da == db and vars(ha) == vars(hb)


def _agrees(lay: _Layout, mid: int) -> bool:
    """Whether this module decodes a sample frame of the type exactly as pymavlink does."""
    args = []
    text = {i for i, _, _ in lay.strings}
    for i, _ in enumerate(lay.names):
        args.append(b"AB\x00" if i in text else (i % 7) + 1)
    try:
        tx = mavlink.MAVLink(None, srcSystem=7, srcComponent=3)
        tx.robust_parsing = True
        frame = bytearray(lay.cls(*args).pack(tx))
        ref = mavlink.MAVLink(None).decode(bytearray(frame))
        head = 10 if frame[0] == mavlink.PROTOCOL_MARKER_V2 else 6
        return _same(_decode(lay, frame, mid, head, frame[1]), ref)
    except Exception:
        return False


def eligible(mid: int) -> bool:
    """Whether a known message id has no array fields (a char[] counts as one field)."""
    cls = mavlink.mavlink_map.get(mid)
    return cls is not None and sum(cls.lengths) == len(cls.lengths)


_LAYOUTS: dict[int, _Layout | None] = {}  # per id once seen: its layout, None for pymavlink's path
_UNSEEN: Any = object()


def layout(mid: int) -> _Layout | None:
    """The checked layout of a message id (worked out and checked on its first frame), None
    when it has arrays, is unknown or decodes differently from pymavlink."""
    try:
        return _LAYOUTS[mid]
    except KeyError:
        pass
    lay = _layout(mid) if eligible(mid) else None
    if lay is not None and not _agrees(lay, mid):
        lay = None
    _LAYOUTS[mid] = lay
    return lay


def fast_decode(frame: bytearray, mid: int, head: int, mlen: int) -> Any | None:
    """The message of one unsigned, CRC-verified frame (exactly its bytes, header ``head`` bytes
    long, payload ``mlen``) as pymavlink's decode builds it; None for a type left to pymavlink."""
    lay = _LAYOUTS.get(mid, _UNSEEN)
    if lay is _UNSEEN:
        lay = layout(mid)
    return None if lay is None else _decode(lay, frame, mid, head, mlen)
