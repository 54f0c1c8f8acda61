"""MAVLink 2 set up in one place: the ardupilotmega v2 dialect, signing helpers, a frame parser.

pymavlink speaks MAVLink 1 unless told otherwise (and signing silently breaks on v1), so this module
sets ``MAVLINK20=1`` before anything imports ``pymavlink.mavutil`` and loads the v2 dialect by name.
Everything in cropduster (and the emulator) encodes and decodes through this module.
"""

from __future__ import annotations

import hashlib
import os
import time
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field

os.environ["MAVLINK20"] = "1"  # must precede any import of pymavlink.mavutil

from pymavlink import mavutil  # noqa: E402  (for connection strings, tlog reading)
from pymavlink.dialects.v20 import ardupilotmega as mavlink  # noqa: E402

__all__ = [
    "mavlink",
    "mavutil",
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


def signing_key_from_file(path: str | os.PathLike) -> bytes:
    """A 32-byte signing key from a file holding either 64 hex digits (text) or 32 raw bytes."""
    try:
        data = open(path, "rb").read()  # noqa: SIM115
    except OSError as exc:
        raise ValueError(f"signing_key_file = {str(path)!r}: {exc.strerror or exc}") from None
    if len(data) == 32:
        return data
    try:
        return signing_key_from_hex(data.decode("ascii"))
    except (UnicodeDecodeError, ValueError):
        raise ValueError(f"signing_key_file = {str(path)!r}: must hold 64 hex digits or 32 raw "
                         f"bytes, got {len(data)} bytes") from None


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


def new_mavlink(
    system_id: int, component_id: int, file: object | None = None
) -> MAVLink:
    """A MAVLink 2 encoder/decoder with robust parsing (bad frames become BAD_DATA, never raise)."""
    for name, v in (("system_id", system_id), ("component_id", component_id)):
        if not (isinstance(v, int) and 0 <= v <= 255):
            raise ValueError(f"{name} = {v!r}: must be an integer in 0..255")
    mav = MAVLink(file if file is not None else BytesSink(), srcSystem=system_id,
                  srcComponent=component_id)
    mav.robust_parsing = True
    return mav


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


def setup_signing(mav: mavlink.MAVLink, cfg: SigningConfig,
                  wall: Callable[[], float] = time.time) -> None:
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
    bad: Counter = field(default_factory=Counter)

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


class FrameParser:
    """Bytes in, decoded messages out; never raises on bad input.

    Wraps a MAVLink object's parser. Garbage, bad CRCs, wrong/missing signatures and unknown message
    ids are counted in ``stats`` and skipped. After a frame fails its CRC the parser rescans from the
    byte after its start marker, so a genuine frame hidden behind a false start marker is not lost.
    """

    def __init__(self, mav: mavlink.MAVLink) -> None:
        self.mav = mav
        self.stats = ParseStats()

    @property
    def pending(self) -> int:
        """Bytes held back waiting for the rest of a frame."""
        return self.mav.buf_len()

    def resync(self) -> list[mavlink.MAVLink_message]:
        """Give up on a partial frame that never completed (a false start marker claiming more
        bytes than will come): skip its marker and parse whatever follows it."""
        mav = self.mav
        if mav.buf_len() == 0:
            return []
        self.stats.bad["stale_partial"] += 1
        mav.buf_index += 1
        mav.expected_length = mavlink.HEADER_LEN_V1 + 2
        return self.feed(b"")

    def feed(self, data: bytes) -> list[mavlink.MAVLink_message]:
        mav = self.mav
        out: list[mavlink.MAVLink_message] = []
        first = True
        while True:
            start = mav.buf_index
            try:
                m = mav.parse_char(data if first else b"")
            except Exception as exc:  # pymavlink raises odd errors on some inputs; never crash
                self.stats.bad["exception:" + type(exc).__name__] += 1
                mav.buf = bytearray()
                mav.buf_index = 0
                mav.expected_length = mavlink.HEADER_LEN_V1 + 2
                m = None
            first = False
            if m is None:
                # a v2 marker whose incompat_flags has unknown bits can never start a frame:
                # skip it now instead of waiting for the length it claims
                i = mav.buf_index
                if mav.buf_len() >= 3 and mav.buf[i] == mavlink.PROTOCOL_MARKER_V2 and \
                        mav.buf[i + 2] & ~mavlink.MAVLINK_IFLAG_SIGNED:
                    mav.buf_index += 1
                    mav.expected_length = mavlink.HEADER_LEN_V1 + 2
                    self.stats.bad["garbage"] += 1
                    continue
                if mav.buf_index > 65536:  # pymavlink only compacts an empty buffer
                    del mav.buf[: mav.buf_index]
                    mav.buf_index = 0
                return out
            if isinstance(m, mavlink.MAVLink_bad_data):
                reason = _reason(getattr(m, "reason", ""))
                self.stats.bad[reason] += 1
                if reason in ("crc", "malformed") and mav.buf_index > start + 1:
                    mav.buf_index = start + 1  # resync just past the false marker
                continue
            if isinstance(m, mavlink.MAVLink_unknown):
                self.stats.bad["unknown_id"] += 1
                continue
            self.stats.frames += 1
            out.append(m)
