"""MAVLink 2 set up in one place: the ardupilotmega v2 dialect, signing helpers, a frame parser,
and pymavlink connections that speak it.

The dialect is the v2 module itself (``pymavlink.dialects.v20.ardupilotmega``), chosen by import,
so nothing here touches the process environment. pymavlink's ``mavutil`` picks one module-wide
dialect from the environment (``MAVLINK20``, ``MAVLINK_DIALECT``) and speaks MAVLink 1 without it
(signing silently breaks on v1); ``connect`` gives each of its connections this module's v2
encoder/decoder instead. Everything in cropduster (and the emulator) encodes and decodes here.
"""

from __future__ import annotations

import binascii
import bisect
import hashlib
import os
import time
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from cropduster.link.fastdecode import fast_decode

__all__ = [
    "mavlink",
    "frame_payload",
    "connect",
    "MAVLink",
    "FrameParser",
    "ParseStats",
    "SigningConfig",
    "signing_key_from_hex",
    "signing_key_from_file",
    "signing_key_from_passphrase",
    "setup_signing",
    "signing_timestamp_now",
    "new_mavlink",
    "BytesSink",
    "enum_name",
    "command_name",
    "result_name",
    "message_name",
]

_EPOCH_2015 = 1420070400.0  # 2015-01-01T00:00:00Z, the MAVLink signing epoch


def signing_timestamp_now(wall: Callable[[], float] = time.time) -> int:
    """Current signing timestamp: 10 us units since 2015-01-01 (the MAVLink 2 definition)."""
    return int((wall() - _EPOCH_2015) * 100_000)


def signing_key_from_hex(text: str) -> bytes:
    """A 32-byte signing key from 64 hex digits; a clear ValueError names the bad value."""
    try:
        key = bytes.fromhex(text.strip())
    except ValueError as exc:
        raise ValueError(f"signing_key = {text!r}: not hexadecimal ({exc})") from None
    if len(key) != 32:
        raise ValueError(f"signing_key = {text!r}: must be 32 bytes (64 hex digits), got {len(key)}")
    return key


KEY_FILE_MAX_BYTES = 256  # more than any key file holds; /dev/zero cannot fill memory


def signing_key_from_file(path: str | os.PathLike[str]) -> bytes:
    """A 32-byte signing key from a file holding either 64 hex digits (text) or 32 raw bytes."""
    try:
        with open(path, "rb") as fh:  # a bounded read: a key is 32 bytes, or 64 digits and a newline
            data = fh.read(KEY_FILE_MAX_BYTES + 1)
    except OSError as exc:
        raise ValueError(f"signing_key_file = {str(path)!r}: {exc.strerror or exc}") from None
    if len(data) == 32:
        return data
    try:
        return signing_key_from_hex(data.decode("ascii"))
    except (UnicodeDecodeError, ValueError):
        raise ValueError(
            f"signing_key_file = {str(path)!r}: must hold 64 hex digits or 32 raw "
            f"bytes, got {len(data)} bytes"
        ) from None


def signing_key_from_passphrase(passphrase: str) -> bytes:
    """The key MAVProxy/QGC derive from a passphrase: SHA-256 of its UTF-8 bytes."""
    return hashlib.sha256(passphrase.encode("utf-8")).digest()


class MAVLink(mavlink.MAVLink):
    """The dialect's MAVLink object with a safer signature check.

    pymavlink records a stream's timestamp *before* verifying the signature, so one forged frame
    with a far-future timestamp would make every later genuine frame look like a replay. Here the
    timestamp is recorded only for frames whose signature verifies.
    """

    def check_signature(self, msgbuf: bytearray, srcSystem: int, srcComponent: int) -> bool:  # noqa: N803
        signing = self.signing
        tlow, thigh = self.mav_sign_unpacker.unpack(msgbuf[-12:-6])
        timestamp = tlow + (thigh << 32)
        h = hashlib.sha256()
        h.update(signing.secret_key)
        h.update(msgbuf[:-6])
        if h.digest()[:6] != bytes(msgbuf[-6:]):
            return False
        stream_key = (msgbuf[-13], srcSystem, srcComponent)
        last = signing.stream_timestamps.get(stream_key)
        if last is not None:
            if timestamp <= last:
                return False
        elif timestamp + 6_000_000 < signing.timestamp:  # a new stream more than 60 s old
            return False
        signing.stream_timestamps[stream_key] = timestamp
        signing.timestamp = max(signing.timestamp, timestamp)
        return True


class BytesSink:
    """A file-like object collecting what a MAVLink object writes (for encoding to bytes)."""

    def __init__(self) -> None:
        self.chunks: list[bytes] = []

    def write(self, data: bytes) -> None:
        self.chunks.append(bytes(data))

    def take(self) -> bytes:
        out = b"".join(self.chunks)
        self.chunks.clear()
        return out


def new_mavlink(system_id: int, component_id: int, file: object | None = None) -> MAVLink:
    """A MAVLink 2 encoder/decoder with robust parsing (bad frames become BAD_DATA, never raise)."""
    for name, v in (("system_id", system_id), ("component_id", component_id)):
        if not (isinstance(v, int) and 0 <= v <= 255):
            raise ValueError(f"{name} = {v!r}: must be an integer in 0..255")
    mav = MAVLink(file if file is not None else BytesSink(), srcSystem=system_id, srcComponent=component_id)
    mav.robust_parsing = True
    return mav


def connect(device: str, *, source_system: int = 255, source_component: int = 0, **kwargs: Any) -> Any:
    """A pymavlink connection (``mavutil.mavlink_connection``: ``tcp:``, ``udpin:``, a serial
    port, a .tlog path; other keywords go to it) speaking MAVLink 2 in this dialect: its
    encoder/decoder is a `new_mavlink` object and it is marked v2, so mavutil never switches
    dialect by itself (it would set ``MAVLINK20`` in the environment at the first v2 frame)."""
    from pymavlink import mavutil  # only here: importing it loads mavutil's own default dialect

    conn = mavutil.mavlink_connection(
        device, source_system=source_system, source_component=source_component, **kwargs
    )
    mav = new_mavlink(source_system, source_component, file=conn)
    mav.robust_parsing = conn.robust_parsing
    conn.mav = mav
    conn.WIRE_PROTOCOL_VERSION = mavlink.WIRE_PROTOCOL_VERSION
    return conn


@dataclass(frozen=True)
class SigningConfig:
    """Signing parameters: the 32-byte key, whether to sign what we send, and a link id (0..255)."""

    key: bytes
    sign_outgoing: bool = True
    link_id: int = 0
    allow_unsigned_ids: frozenset[int] = frozenset()

    def __post_init__(self) -> None:
        if not isinstance(self.key, bytes | bytearray) or len(self.key) != 32:
            raise ValueError(f"key = {self.key!r}: must be 32 bytes")
        if not (0 <= self.link_id <= 255):
            raise ValueError(f"link_id = {self.link_id!r}: must be in 0..255")


def setup_signing(mav: mavlink.MAVLink, cfg: SigningConfig, wall: Callable[[], float] = time.time) -> None:
    """Enable MAVLink 2 signing on ``mav``: outgoing frames signed, unsigned ones rejected
    unless their message id is in ``cfg.allow_unsigned_ids`` (e.g. RADIO_STATUS)."""
    s = mav.signing
    s.secret_key = bytes(cfg.key)
    s.sign_outgoing = cfg.sign_outgoing
    s.link_id = cfg.link_id
    s.timestamp = max(s.timestamp, signing_timestamp_now(wall))
    allowed = cfg.allow_unsigned_ids
    s.allow_unsigned_callback = (lambda _mav, msg_id: msg_id in allowed) if allowed else None


@dataclass
class ParseStats:
    """Counters of what a FrameParser dropped, by reason."""

    frames: int = 0
    bad: Counter[str] = field(default_factory=Counter)

    @property
    def dropped(self) -> int:
        return sum(self.bad.values())


def _reason(text: str) -> str:
    t = text.lower()
    if "signature" in t:
        return "signature"
    if "crc" in t:
        return "crc"
    if "prefix" in t:
        return "garbage"
    if "length" in t or "unpack" in t:
        return "malformed"
    return "other"


_V1, _V2 = mavlink.PROTOCOL_MARKER_V1, mavlink.PROTOCOL_MARKER_V2
_SIG_LEN = mavlink.MAVLINK_SIGNATURE_BLOCK_LEN
_REV8 = bytes(int(f"{i:08b}"[::-1], 2) for i in range(256))
# the longest payload each known message id can carry on the wire (v2 truncates, never extends)
_MAX_LEN = {mid: cls.unpacker.size for mid, cls in mavlink.mavlink_map.items()}
_CRC_EXTRA = {mid: cls.crc_extra for mid, cls in mavlink.mavlink_map.items()}
_V1_MAX = np.full(256, -1, dtype=np.int16)
_V2_MAX = np.full(1 << 16, -1, dtype=np.int16)  # every known id is < 2**16
for _mid, _n in _MAX_LEN.items():
    _V2_MAX[_mid] = _n
    if _mid < 256:
        _V1_MAX[_mid] = _n
_NEED, _REJECT = -1, 0
SCAN_MIN = 64  # below this many bytes a plain find() loop beats the vectorised scan


def enum_name(enum: str, value: int) -> str:
    """A MAVLink enum value as people read it: ``enum_name("MAV_CMD", 183)`` is
    'MAV_CMD_DO_SET_SERVO (183)'; a value the dialect does not define is 'MAV_CMD 9999'."""
    entry = mavlink.enums.get(enum, {}).get(value)
    return f"{entry.name} ({value})" if entry is not None else f"{enum} {value}"


def command_name(cmd: int) -> str:
    """'MAV_CMD_NAV_TAKEOFF (22)': a command by name and number, for errors and logs."""
    return enum_name("MAV_CMD", cmd)


def result_name(result: int) -> str:
    """'MAV_RESULT_FAILED (4)': a COMMAND_ACK result by name and number, for errors and logs."""
    return enum_name("MAV_RESULT", result)


def message_name(msgid: int) -> str:
    """'GLOBAL_POSITION_INT (33)': a message id by name and number ('message 9999' if unknown)."""
    cls = mavlink.mavlink_map.get(msgid)
    return f"{cls.msgname} ({msgid})" if cls is not None else f"message {msgid}"


def frame_payload(frame: bytes) -> tuple[int, bytes] | None:
    """(message id, payload as sent) of one raw MAVLink 1 or 2 frame, None if it is neither.
    MAVLink 2 trims a payload's trailing zeros: pad it back before reading fixed fields."""
    if len(frame) >= 10 and frame[0] == 0xFD:
        return frame[7] | frame[8] << 8 | frame[9] << 16, frame[10 : 10 + frame[1]]
    if len(frame) >= 6 and frame[0] == 0xFE:
        return frame[5], frame[6 : 6 + frame[1]]
    return None


def x25_crc(data: bytes | bytearray) -> int:
    """MAVLink's X.25 CRC (CRC-16/MCRF4XX) at C speed: the reflected CCITT CRC is the bit
    reversal of binascii's unreflected one over bit-reversed bytes."""
    c = binascii.crc_hqx(data.translate(_REV8), 0xFFFF)
    return _REV8[c & 0xFF] << 8 | _REV8[c >> 8]


def _candidates(buf: bytearray, start: int) -> np.ndarray:
    """Positions >= ``start`` where a frame could begin: a marker whose header names a known
    message id with a payload length it can have, a valid incompat_flags, or a marker too close
    to the end for its header to be judged yet. Vectorised, so garbage of any shape costs a few
    array operations per byte."""
    a = np.frombuffer(bytes(buf[start:]), dtype=np.uint8)
    n = len(a)
    ok = np.zeros(n, dtype=bool)
    if n > 5:
        h = a[: n - 5]
        ok[: n - 5] |= (h == _V1) & (a[1 : n - 4].astype(np.int16) <= _V1_MAX[a[5:]])
    if n > 9:
        h = a[: n - 9]
        mid = a[7 : n - 2].astype(np.intp) | (a[8 : n - 1].astype(np.intp) << 8)
        ok[: n - 9] |= (
            (h == _V2)
            & (a[2 : n - 7] & 0xFE == 0)
            & (a[9:] == 0)
            & (a[1 : n - 8].astype(np.int16) <= _V2_MAX[mid])
        )
    tail = max(0, n - 9)
    ok[tail:] |= (a[tail:] == _V1) | (a[tail:] == _V2)
    return np.flatnonzero(ok) + start


class FrameParser:
    """Bytes in, decoded messages out; never raises on bad input, and garbage costs O(bytes).

    Its own scan finds frame candidates (a marker, a known message id, a payload length that id
    can have) and checks their CRC at C speed; only a frame whose CRC verifies is decoded: an
    unsigned frame of a type without arrays, on a link without a key, by
    cropduster.link.fastdecode, everything else by pymavlink's decoder (which checks the
    signature). A candidate that fails is skipped one byte, so the first genuine frame after any
    garbage is found. Unknown message ids cannot be CRC-checked and are skipped as garbage (a
    frame of an unknown id is never consumed, so never swallows a good frame behind it). Counters
    of what was dropped, by reason, are in ``stats``; at most one incomplete frame (<= 280 bytes)
    is held back.
    """

    def __init__(self, mav: mavlink.MAVLink) -> None:
        self.mav = mav
        self.stats = ParseStats()
        self._buf = bytearray()

    @property
    def _fast(self) -> bool:
        """Whether unsigned frames may skip pymavlink's decode: not once a signing key is set
        (pymavlink then asks its allow_unsigned_callback, or refuses them)."""
        return self.mav.signing.secret_key is None

    @property
    def pending(self) -> int:
        """Bytes held back waiting for the rest of a frame."""
        return len(self._buf)

    def resync(self) -> list[mavlink.MAVLink_message]:
        """Give up on a partial frame that never completed (a false start marker claiming more
        bytes than will come): skip its marker and parse whatever follows it."""
        if not self._buf:
            return []
        self.stats.bad["stale_partial"] += 1
        del self._buf[:1]
        return self.feed(b"")

    def feed(self, data: bytes) -> list[mavlink.MAVLink_message]:
        buf = self._buf
        buf += data
        out: list[mavlink.MAVLink_message] = []
        n = len(buf)
        pos = 0
        cands: list[int] | None = None
        while pos < n:
            if buf[pos] in (_V1, _V2):
                r = self._frame_at(pos, out)
                if r == _NEED:
                    break
                if r > 0:
                    pos += r
                    continue
            # garbage at pos: jump to the next candidate
            self.stats.bad["garbage"] += 1
            if n - pos < SCAN_MIN:
                pos = _next_marker(buf, pos + 1, n)
                continue
            if cands is None:
                cands = _candidates(buf, pos + 1).tolist()
            k = bisect.bisect_left(cands, pos + 1)
            pos = cands[k] if k < len(cands) else n
        del buf[:pos]
        return out

    def _frame_at(self, pos: int, out: list[mavlink.MAVLink_message]) -> int:
        """Judge the candidate at ``pos``: the bytes consumed (a frame, decoded or refused after
        its CRC verified), _REJECT (not a frame: skip one byte) or _NEED (wait for more bytes)."""
        buf = self._buf
        avail = len(buf) - pos
        bad = self.stats.bad
        if buf[pos] == _V1:
            if avail < 6:
                return _NEED
            mid = buf[pos + 5]
            head, sig = 6, 0
        else:
            if avail < 3:
                return _NEED
            flags = buf[pos + 2]
            if flags & ~mavlink.MAVLINK_IFLAG_SIGNED:
                return _REJECT
            if avail < 10:
                return _NEED
            mid = buf[pos + 7] | buf[pos + 8] << 8 | buf[pos + 9] << 16
            head, sig = 10, (_SIG_LEN if flags & mavlink.MAVLINK_IFLAG_SIGNED else 0)
        mlen = buf[pos + 1]
        limit = _MAX_LEN.get(mid)
        if limit is None or mlen > limit:  # an unknown id (no CRC to check) or too long
            return _REJECT
        end = pos + head + mlen  # the CRC's first byte
        if avail < head + mlen + 2 + sig:
            return _NEED
        crcbuf = buf[pos + 1 : end]
        crcbuf.append(_CRC_EXTRA[mid])
        if x25_crc(crcbuf) != buf[end] | buf[end + 1] << 8:
            bad["crc"] += 1
            return _REJECT
        size = head + mlen + 2 + sig
        if not sig and self._fast:  # unsigned, no key: cropduster.link.fastdecode
            m = fast_decode(buf[pos : pos + size], mid, head, mlen)
            if m is not None:
                self.stats.frames += 1
                out.append(m)
                return size
        try:
            m = self.mav.decode(buf[pos : pos + size])
        except mavlink.MAVError as exc:
            bad[_reason(str(exc))] += 1
            return size
        except Exception as exc:  # pymavlink raises odd errors on some inputs; never crash
            bad["exception:" + type(exc).__name__] += 1
            return size
        self.stats.frames += 1
        out.append(m)
        return size


def _next_marker(buf: bytearray, start: int, n: int) -> int:
    """The first marker byte at or after ``start`` (n if none)."""
    i, j = buf.find(_V1, start), buf.find(_V2, start)
    if i < 0:
        return j if j >= 0 else n
    return i if j < 0 else min(i, j)
