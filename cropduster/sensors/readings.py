"""Ground-sensor readings: the one schema shared by the emulator's world and the planner
(import it from cropduster.sensors, with the readings' validation).

A reading travels as one JSON object per UDP datagram (or one per line in a file)::

    {"sensor": ID, "t": SECONDS, "x_m": X, "y_m": Y, "value": V}

``sensor`` is a non-negative integer id or a non-empty string, ``t`` the time of the sample in
seconds (simulated or wall clock, as the source defines), ``x_m``/``y_m`` the sensor position in the
field's local frame (metres, x east, y north) and ``value`` the measured pest density (model units,
>= 0 in truth but noisy readings may dip below). Every number must be finite; a missing key, an
unknown key, a wrong type or a NaN raises :class:`ReadingError` naming the field and value.

A weather station on the same network sends the wind instead of a density (docs/reference.md
"Readings")::

    {"sensor": ID, "kind": "wind", "t": SECONDS, "x_m": X, "y_m": Y, "wind_m_s": S, "wind_from_deg": D}

``wind_m_s`` >= 0 and ``wind_from_deg`` in 0..360 (where it blows from, clockwise from north);
decode gives a :class:`WindReading`, validated like a pest reading but never given to the estimate.
"""

from __future__ import annotations

import json
import math
import re
import sys
from collections.abc import Iterator, Sequence
from dataclasses import dataclass

import numpy as np

from cropduster.errors import ConfigError
from cropduster.validate import real

__all__ = [
    "FIELDS",
    "WIND_FIELDS",
    "Reading",
    "ReadingBatch",
    "ReadingError",
    "WindReading",
    "decode",
    "encode",
    "encode_many",
    "wind_cell",
    "wind_from_cell",
]

FIELDS = ("sensor", "t", "x_m", "y_m", "value")
_NUMBERS = FIELDS[1:]
WIND_FIELDS = ("sensor", "kind", "t", "x_m", "y_m", "wind_m_s", "wind_from_deg")


class ReadingError(ConfigError):
    """A sensor reading is malformed: key "reading.<field>", the offending value and why."""

    def __init__(self, field: str, value: object, reason: str) -> None:
        self.field = field
        super().__init__(f"reading.{field}", value, reason)


def _number(name: str, v: object) -> float:
    """A finite float, or a ReadingError naming the field."""
    return real(name, v, error=ReadingError)


@dataclass(frozen=True)
class Reading:
    """One sample of one ground sensor: id, time (s), position (m, local ENU) and value."""

    sensor: int | str
    t: float
    x_m: float
    y_m: float
    value: float

    def __post_init__(self) -> None:
        s = self.sensor
        if type(s) is not int or s < 0:  # an id that is a plain int >= 0 passes at once
            if isinstance(s, bool) or not isinstance(s, int | str):
                raise ReadingError("sensor", s, "must be an integer id or a string")
            if isinstance(s, int) and s < 0:
                raise ReadingError("sensor", s, "must be >= 0")
            if isinstance(s, str) and not s:
                raise ReadingError("sensor", s, "must not be empty")
        for name in _NUMBERS:
            v = getattr(self, name)
            if type(v) is not float or not math.isfinite(v):
                object.__setattr__(self, name, _number(name, v))

    def to_dict(self) -> dict[str, object]:
        """The reading as its JSON object."""
        return {"sensor": self.sensor, "t": self.t, "x_m": self.x_m, "y_m": self.y_m, "value": self.value}


@dataclass(frozen=True)
class WindReading:
    """One sample of a weather station: id, time (s), position (m, local ENU), the wind's speed
    (m/s, >= 0) and where it blows from (degrees clockwise from north, 0..360)."""

    sensor: int | str
    t: float
    x_m: float
    y_m: float
    wind_m_s: float
    wind_from_deg: float

    def __post_init__(self) -> None:
        Reading(self.sensor, self.t, self.x_m, self.y_m, 0.0)  # the shared fields, checked alike
        for name in ("t", "x_m", "y_m", "wind_m_s", "wind_from_deg"):
            object.__setattr__(self, name, _number(name, getattr(self, name)))
        if self.wind_m_s < 0:
            raise ReadingError("wind_m_s", self.wind_m_s, "must be a finite speed >= 0 (m/s)")
        if not 0.0 <= self.wind_from_deg <= 360.0:
            raise ReadingError("wind_from_deg", self.wind_from_deg, "must be in 0..360 (degrees from north)")

    @property
    def kind(self) -> str:
        """The reading's kind, as its JSON object names it."""
        return "wind"

    @property
    def value(self) -> float:
        """No pest density: 0, so the validator's value checks pass a wind reading (its own
        bounds are checked here); the service keeps wind readings out of the estimate."""
        return 0.0

    def to_dict(self) -> dict[str, object]:
        """The reading as its JSON object."""
        return {
            "sensor": self.sensor,
            "kind": "wind",
            "t": self.t,
            "x_m": self.x_m,
            "y_m": self.y_m,
            "wind_m_s": self.wind_m_s,
            "wind_from_deg": self.wind_from_deg,
        }


_WIND_CELL = re.compile(r"wind (\S+) m/s from (\S+)")


def wind_cell(wind_m_s: float, wind_from_deg: float) -> str:
    """A wind reading's value cell in readings.csv (its columns are a pest reading's)."""
    return f"wind {float(wind_m_s)!r} m/s from {float(wind_from_deg)!r}"


def wind_from_cell(cell: str) -> tuple[str, str] | None:
    """(speed, from) as written by `wind_cell`, or None when `cell` is not a wind cell."""
    m = _WIND_CELL.fullmatch(cell.strip())
    return None if m is None else (m.group(1), m.group(2))


def encode(reading: Reading | WindReading) -> bytes:
    """A reading as one compact UTF-8 JSON object (one datagram)."""
    return json.dumps(reading.to_dict(), separators=(",", ":"), allow_nan=False).encode("utf-8")


def encode_many(sensors: Sequence[int | str], t: float, x_m, y_m, values) -> list[bytes]:
    """Many readings taken at one time ``t``, validated in bulk, each encoded exactly as
    :func:`encode` would (a fast path for a simulated sensor network)."""
    t = _number("t", t)
    cols = {"x_m": x_m, "y_m": y_m, "value": values}
    arrays = {}
    for name, col in cols.items():
        a = np.asarray(col, dtype=float).reshape(-1)
        if len(a) != len(sensors):
            raise ReadingError(name, len(a), f"needs {len(sensors)} values (one per sensor)")
        bad = np.flatnonzero(~np.isfinite(a))
        if bad.size:
            raise ReadingError(name, float(a[bad[0]]), "must be finite (not NaN or infinity)")
        arrays[name] = a.tolist()
    head = f',"t":{t!r},"x_m":'
    out = []
    for s, x, y, v in zip(sensors, arrays["x_m"], arrays["y_m"], arrays["value"], strict=True):
        if isinstance(s, bool) or not isinstance(s, int | str) or s == "" or (isinstance(s, int) and s < 0):
            Reading(s, t, x, y, v)  # raises the precise ReadingError
        sid = str(s) if isinstance(s, int) else json.dumps(s)
        out.append(f'{{"sensor":{sid}{head}{x!r},"y_m":{y!r},"value":{v!r}}}'.encode())
    return out


MAX_DATAGRAM = 64 * 1024  # bytes; a longer datagram is refused before it is parsed
MAX_SENSOR_ID = 2**63 - 1
MAX_SENSOR_NAME = 64  # characters


def _preview(data: object) -> object:
    """What an error shows of a datagram: short ones whole, long ones by their start and size."""
    if isinstance(data, bytes | bytearray | str) and len(data) > 80:
        return f"{data[:60]!r}... ({len(data)} {'chars' if isinstance(data, str) else 'bytes'})"
    return data


def _key(k: str) -> str:
    """A key from the input as an error may name it: ASCII (escapes shown), at most 64 chars."""
    return ascii(k)[1:-1][:64]


def _no_duplicates(pairs: list[tuple[str, object]]) -> dict[str, object]:
    """A JSON object's pairs as a dict; a key given twice is a ReadingError."""
    obj: dict[str, object] = {}
    for k, v in pairs:
        if k in obj:
            raise ReadingError(_key(k), _preview(v), "duplicate key (a reading names each field once)")
        obj[k] = v
    return obj


def _check_sensor_id(s: object) -> None:
    """A sensor id is an integer in 0..2**63-1 or a printable string of 1..64 characters."""
    if isinstance(s, int) and not isinstance(s, bool) and not 0 <= s <= MAX_SENSOR_ID:
        raise ReadingError("sensor", _preview(str(s)), f"must be an integer in 0..{MAX_SENSOR_ID}")
    if isinstance(s, str) and not (0 < len(s) <= MAX_SENSOR_NAME and s.isprintable()):
        raise ReadingError(
            "sensor", _preview(s), f"must be a printable string of 1..{MAX_SENSOR_NAME} characters"
        )


# The compact form `encode` and a sensor network write: a plain id and five JSON numbers, in
# FIELDS order. decode reads it without the JSON parser; anything else goes through the parser.
_NUM = rb"(-?(?:0|[1-9][0-9]{0,30})(?:\.[0-9]{1,40})?(?:[eE][-+]?[0-9]{1,3})?)"
_COMPACT = re.compile(
    rb'\{"sensor":(0|[1-9][0-9]{0,18}),"t":'
    + _NUM
    + rb',"x_m":'
    + _NUM
    + rb',"y_m":'
    + _NUM
    + rb',"value":'
    + _NUM
    + rb"\}"
)


def _json_number(token: bytes) -> float:
    """A JSON number token as json.loads and Reading make it: float() rounds every token as the
    parser does, but for the integer token "-0", which the parser reads as the int 0 (0.0)."""
    return 0.0 if token == b"-0" else float(token)


def _decode_compact(data: bytes | bytearray) -> Reading | None:
    """The reading of a datagram in the compact form, or None for any other datagram (and for
    one whose numbers are out of range: the parser's path names the field)."""
    m = _COMPACT.fullmatch(data)
    if m is None:
        return None
    sensor = int(m.group(1))
    t, x, y, v = map(_json_number, m.group(2, 3, 4, 5))
    if sensor > MAX_SENSOR_ID or not all(map(math.isfinite, (t, x, y, v))):
        return None
    return Reading(sensor, t, x, y, v)


def decode(data: bytes | bytearray | memoryview | str) -> Reading | WindReading:
    """Parse and validate one datagram (at most MAX_DATAGRAM bytes of UTF-8 JSON). Whatever the
    input, the only exception is ReadingError, naming the first bad field."""
    if isinstance(data, bytes | bytearray) and len(data) <= MAX_DATAGRAM:
        fast = _decode_compact(data)
        if fast is not None:
            return fast
    return _decode_json(data)


def _decode_json(data: bytes | bytearray | memoryview | str) -> Reading | WindReading:
    """`decode` through the JSON parser: any form, every check, the first bad field named."""
    if isinstance(data, memoryview):
        data = data.tobytes()
    if not isinstance(data, bytes | bytearray | str):
        raise ReadingError("<datagram>", type(data).__name__, "must be bytes or str")
    if len(data) > MAX_DATAGRAM:
        raise ReadingError("<datagram>", _preview(data), f"longer than {MAX_DATAGRAM} bytes")
    try:
        text = data.decode("utf-8") if isinstance(data, bytes | bytearray) else data
        obj = json.loads(
            text,
            parse_constant=float,  # NaN/Infinity -> caught below
            object_pairs_hook=_no_duplicates,
        )
    except (UnicodeDecodeError, ValueError, RecursionError) as exc:  # JSONDecodeError, > 4300 digits
        if isinstance(exc, ReadingError):
            raise
        raise ReadingError(
            "<datagram>", _preview(data), f"not a JSON object ({type(exc).__name__}: {str(exc)[:100]})"
        ) from None
    if not isinstance(obj, dict):
        raise ReadingError("<datagram>", _preview(data), "must be a JSON object")
    wind = "kind" in obj
    if wind and obj["kind"] != "wind":
        raise ReadingError("kind", _preview(obj["kind"]), 'must be "wind" (a pest reading has no kind)')
    fields = WIND_FIELDS if wind else FIELDS
    for name in fields:
        if name not in obj:
            raise ReadingError(name, None, "missing")
    extra = sorted(set(obj) - set(fields))
    if extra:
        raise ReadingError(_key(extra[0]), _preview(obj[extra[0]]), "unknown field")
    _check_sensor_id(obj["sensor"])
    for name in fields[1:]:
        v = obj[name]
        if isinstance(v, int) and not isinstance(v, bool) and abs(v) > sys.float_info.max:
            raise ReadingError(name, _preview(str(v)), "must be finite (too large for a float)")
    if wind:
        return WindReading(*(obj[k] for k in fields if k != "kind"))
    return Reading(**{k: obj[k] for k in FIELDS})


@dataclass(frozen=True, eq=False)
class ReadingBatch:
    """Readings as arrays: the fast path between a simulated world or the service's validation
    and the controller. A sensor network's sample is taken together at one time ``t``; readings
    taken at their own times carry them in ``times`` (``t`` is then the latest). Iterating yields
    :class:`Reading` objects, so a batch is a sequence of readings wherever one is expected."""

    t: float
    sensors: tuple[int | str, ...]
    positions_m: np.ndarray
    values: np.ndarray
    times: np.ndarray | None = None  # per reading (s), when they were not taken together

    def __post_init__(self) -> None:
        object.__setattr__(self, "t", _number("t", self.t))
        pos = np.asarray(self.positions_m, dtype=float).reshape(-1, 2)
        val = np.asarray(self.values, dtype=float).reshape(-1)
        if not (len(pos) == len(val) == len(self.sensors)):
            raise ReadingError(
                "value", len(val), f"needs {len(self.sensors)} values and positions (one per sensor)"
            )
        arrays = [pos, val]
        if self.times is not None:
            times = np.asarray(self.times, dtype=float).reshape(-1)
            if len(times) != len(val):
                raise ReadingError("t", len(times), f"needs {len(val)} times (one per reading)")
            object.__setattr__(self, "times", times)
            arrays.append(times)
        for arr in arrays:
            arr.flags.writeable = False
        object.__setattr__(self, "sensors", tuple(self.sensors))
        object.__setattr__(self, "positions_m", pos)
        object.__setattr__(self, "values", val)

    def __len__(self) -> int:
        return len(self.sensors)

    def t_each(self) -> np.ndarray:
        """Each reading's time (s): ``times``, or ``t`` for every reading."""
        return np.full(len(self.sensors), self.t) if self.times is None else self.times

    def __iter__(self) -> Iterator[Reading]:
        for s, t, (x, y), v in zip(
            self.sensors, self.t_each().tolist(), self.positions_m.tolist(), self.values.tolist(), strict=True
        ):
            yield Reading(s, t, x, y, v)

    def encode(self) -> list[bytes]:
        """One datagram per reading (see :func:`encode_many`; each by :func:`encode` when the
        readings have times of their own)."""
        if self.times is not None:
            return [encode(r) for r in self]
        return encode_many(self.sensors, self.t, self.positions_m[:, 0], self.positions_m[:, 1], self.values)

    @staticmethod
    def joined(batches: Sequence[ReadingBatch]) -> ReadingBatch:
        """One batch of the readings of ``batches``, in order, each at its own time."""
        if len(batches) == 1:
            return batches[0]
        times = np.concatenate([b.t_each() for b in batches])
        return ReadingBatch(
            float(times.max()) if len(times) else 0.0,
            tuple(s for b in batches for s in b.sensors),
            np.concatenate([b.positions_m for b in batches]),
            np.concatenate([b.values for b in batches]),
            times,
        )
