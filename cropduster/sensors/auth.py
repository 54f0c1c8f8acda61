"""Signed sensor datagrams: HMAC-SHA256 over the datagram's own bytes, with a per-sensor counter
that refuses replays. The wire format for sensor makers is in docs/sensors.md.

A signed datagram is a reading's JSON object with two more members, ``ctr`` (an integer that
grows with every datagram the sensor sends) and, last, ``mac``::

    {"sensor":7,"t":12.5,"x_m":40.0,"y_m":80.0,"value":1.25,"ctr":1042,"mac":"<64 hex digits>"}

``mac`` is HMAC-SHA256(key, body) in lower-case hex, where ``body`` is the datagram's bytes with
the trailing ``,"mac":"..."`` member removed (everything before it, then ``}``). The MAC covers the
bytes as sent, so no re-serialisation of floats can break it. A verifier refuses a datagram whose
counter is not above the last one it accepted from that sensor (a replay, or a reordering).
"""

from __future__ import annotations

import hashlib
import hmac
import json
import re
import time
from collections.abc import Container, Mapping
from dataclasses import dataclass, field

from cropduster.sensors.readings import Reading, ReadingBatch, ReadingError, WindReading, decode

__all__ = ["AuthError", "SensorKeys", "Signer", "Verifier", "sign", "read_keys"]

MAC_BYTES = 32
_TAIL = re.compile(rb',\s*"mac"\s*:\s*"([0-9a-fA-F]*)"\s*}\s*$')
SHARED = "*"  # the key file's id for a key every sensor shares
MAX_COUNTER = 2**63 - 1


class AuthError(ReadingError):
    """A datagram failed authentication: ``kind`` is one of AUTH_REASONS, the message says why."""

    def __init__(self, kind: str, field: str, value: object, why: str) -> None:
        super().__init__(field, value, why)
        self.kind = kind


AUTH_REASONS = ("unsigned", "forged", "replayed", "unregistered")


@dataclass(frozen=True)
class SensorKeys:
    """Per-sensor keys (sensor id -> key bytes) and an optional key shared by all the others."""

    per_sensor: Mapping[int | str, bytes] = field(default_factory=dict)
    shared: bytes | None = None

    def key_for(self, sensor: int | str) -> bytes | None:
        return self.per_sensor.get(sensor, self.shared)

    def __bool__(self) -> bool:
        return bool(self.per_sensor) or self.shared is not None


def _sensor_id(text: str) -> int | str:
    text = text.strip()
    return int(text) if text.isdigit() else text


def parse_key(text: str, where: str) -> bytes:
    """A key as hex (at least 16 bytes: shorter keys are guessable)."""
    try:
        key = bytes.fromhex(text.strip())
    except ValueError:
        raise ReadingError(where, text[:20], "must be a key in hex") from None
    if len(key) < 16:
        raise ReadingError(where, f"{len(key)} bytes", "a key needs at least 16 bytes (32 hex digits)")
    return key


def read_keys(path: str, text: str) -> SensorKeys:
    """A keys file: lines ``ID,KEY_HEX`` (``*`` as the id: the shared key), ``#`` comments, an
    optional header ``id,key``. Errors name the file and line."""
    per: dict[int | str, bytes] = {}
    shared = None
    for n, raw in enumerate(text.splitlines(), 1):
        line = raw.strip()
        if not line or line.startswith("#") or (n == 1 and line.replace(" ", "").lower() == "id,key"):
            continue
        parts = line.split(",")
        if len(parts) != 2 or not parts[0].strip():
            raise ReadingError(f"{path}:{n}", line[:40], "must be ID,KEY_HEX")
        sid, key = parts[0].strip(), parse_key(parts[1], f"{path}:{n}")
        if sid == SHARED:
            shared = key
        else:
            sensor = _sensor_id(sid)
            if sensor in per:
                raise ReadingError(f"{path}:{n}", sid, "a second key for this sensor")
            per[sensor] = key
    return SensorKeys(per, shared)


def sign(reading: Reading | WindReading, counter: int, key: bytes) -> bytes:
    """A reading as one signed datagram (the reference encoding, see the module doc)."""
    if not 0 <= counter <= MAX_COUNTER:
        raise ReadingError("ctr", counter, f"must be in 0..{MAX_COUNTER}")
    obj = {**reading.to_dict(), "ctr": int(counter)}
    body = json.dumps(obj, separators=(",", ":"), allow_nan=False).encode()
    mac = hmac.new(key, body, hashlib.sha256).hexdigest()
    return body[:-1] + f',"mac":"{mac}"}}'.encode()


def split(data: bytes) -> tuple[bytes, bytes] | None:
    """(body, mac) of a signed datagram, or None when it carries no trailing mac member."""
    m = _TAIL.search(data)
    if m is None:
        return None
    try:
        mac = bytes.fromhex(m.group(1).decode())
    except ValueError:
        mac = b""
    return data[: m.start()] + b"}", mac


class Verifier:
    """Checks signed datagrams against the keys and refuses replays; state per registered
    sensor only (at most one counter per key holder), so unknown ids cost nothing."""

    def __init__(self, keys: SensorKeys, registered: Container[object] | None = None) -> None:
        self.keys = keys
        self.registered = registered
        self._last: dict[int | str, int] = {}

    def open(self, data: bytes | bytearray | memoryview | str) -> Reading | WindReading:
        """The reading a datagram carries, if it is signed by its sensor's key with a fresh
        counter; else AuthError (reason in AUTH_REASONS) or ReadingError (malformed)."""
        raw = data.encode() if isinstance(data, str) else bytes(data)
        parts = split(raw)
        if parts is None:
            decode(raw)  # malformed beats unsigned: say what is wrong with it first
            raise AuthError("unsigned", "mac", None, "missing: this planner accepts signed readings only")
        body, mac = parts
        try:
            obj = json.loads(body)
        except ValueError:
            decode(body)
            raise
        if not isinstance(obj, dict) or "ctr" not in obj:
            raise AuthError("unsigned", "ctr", None, "missing: a signed reading carries a counter")
        ctr = obj.pop("ctr")
        if isinstance(ctr, bool) or not isinstance(ctr, int) or not 0 <= ctr <= MAX_COUNTER:
            raise ReadingError("ctr", ctr, f"must be an integer in 0..{MAX_COUNTER}")
        reading = decode(json.dumps(obj))
        sensor = reading.sensor
        if self.registered is not None and sensor not in self.registered:
            raise AuthError("unregistered", "sensor", sensor, "not in the mission's sensor registry")
        key = self.keys.key_for(sensor)
        if key is None:
            raise AuthError("unregistered", "sensor", sensor, "no key for this sensor")
        good = hmac.new(key, body, hashlib.sha256).digest()
        if len(mac) != MAC_BYTES or not hmac.compare_digest(good, mac):
            raise AuthError("forged", "mac", sensor, "does not match the sensor's key")
        last = self._last.get(sensor)
        if last is not None and ctr <= last:
            raise AuthError("replayed", "ctr", ctr, f"not above this sensor's last counter {last}")
        self._last[sensor] = ctr
        return reading


class Signer:
    """Signs readings as datagrams, a counter per sensor starting at the wall clock in
    microseconds (so a restarted sender stays above its old counters): the hook a simulated
    sensor network (the emulator's world) calls when the planner is given keys."""

    def __init__(self, keys: SensorKeys, start: int | None = None) -> None:
        self.keys = keys
        self.start = time.time_ns() // 1000 if start is None else int(start)
        self._ctr: dict[int | str, int] = {}

    def sign(self, reading: Reading) -> bytes:
        """One reading as a signed datagram; ReadingError when its sensor has no key."""
        key = self.keys.key_for(reading.sensor)
        if key is None:
            raise ReadingError("sensor", reading.sensor, "no key for this sensor")
        ctr = self._ctr.get(reading.sensor, self.start) + 1
        self._ctr[reading.sensor] = ctr
        return sign(reading, ctr, key)

    def sign_batch(self, batch: ReadingBatch) -> list[bytes]:
        """Every reading of a batch (a network's sample) as one signed datagram each."""
        return [self.sign(r) for r in batch]
