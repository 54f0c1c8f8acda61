"""Ground-sensor readings: the one schema shared by the emulator's world and the planner.

A reading travels as one JSON object per UDP datagram (or one per line in a file)::

    {"sensor": ID, "t": SECONDS, "x_m": X, "y_m": Y, "value": V}

``sensor`` is a non-negative integer id or a non-empty string, ``t`` the time of the sample in
seconds (simulated or wall clock, as the source defines), ``x_m``/``y_m`` the sensor position in the
field's local frame (metres, x east, y north) and ``value`` the measured pest density (model units,
>= 0 in truth but noisy readings may dip below). Every number must be finite; a missing key, an
unknown key, a wrong type or a NaN raises :class:`ReadingError` naming the field and value.
"""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from cropduster.errors import CropdusterError

__all__ = ["Reading", "ReadingError", "FIELDS", "encode", "encode_many", "decode"]

FIELDS = ("sensor", "t", "x_m", "y_m", "value")


class ReadingError(CropdusterError, ValueError):
    """A sensor reading is malformed; the message names the field and the offending value."""

    def __init__(self, field: str, value: object, reason: str) -> None:
        self.field = field
        self.value = value
        self.reason = reason
        super().__init__(f"reading.{field} = {value!r}: {reason}")


def _number(name: str, v: object) -> float:
    if isinstance(v, bool) or not isinstance(v, int | float):
        raise ReadingError(name, v, "must be a number")
    f = float(v)
    if not math.isfinite(f):
        raise ReadingError(name, v, "must be finite (not NaN or infinity)")
    return f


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
        if isinstance(s, bool) or not isinstance(s, int | str):
            raise ReadingError("sensor", s, "must be an integer id or a string")
        if isinstance(s, int) and s < 0:
            raise ReadingError("sensor", s, "must be >= 0")
        if isinstance(s, str) and not s:
            raise ReadingError("sensor", s, "must not be empty")
        for name in ("t", "x_m", "y_m", "value"):
            object.__setattr__(self, name, _number(name, getattr(self, name)))

    def to_dict(self) -> dict[str, object]:
        return {"sensor": self.sensor, "t": self.t, "x_m": self.x_m, "y_m": self.y_m,
                "value": self.value}


def encode(reading: Reading) -> bytes:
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
        if isinstance(s, bool) or not isinstance(s, int | str) or s == "" or (
                isinstance(s, int) and s < 0):
            Reading(s, t, x, y, v)  # raises the precise ReadingError
        sid = str(s) if isinstance(s, int) else json.dumps(s)
        out.append(f'{{"sensor":{sid}{head}{x!r},"y_m":{y!r},"value":{v!r}}}'.encode())
    return out


def decode(data: bytes | str) -> Reading:
    """Parse and validate one datagram; ReadingError names the first bad field."""
    try:
        text = data.decode("utf-8") if isinstance(data, bytes | bytearray) else data
        obj = json.loads(text, parse_constant=lambda c: float(c))  # NaN/Infinity -> caught below
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise ReadingError("<datagram>", data, f"not a JSON object ({exc})") from None
    if not isinstance(obj, dict):
        raise ReadingError("<datagram>", obj, "must be a JSON object")
    for name in FIELDS:
        if name not in obj:
            raise ReadingError(name, None, "missing")
    extra = sorted(set(obj) - set(FIELDS))
    if extra:
        raise ReadingError(extra[0], obj[extra[0]], "unknown field")
    return Reading(**{k: obj[k] for k in FIELDS})


# validation with reasons lives in its own module (re-exported here: one place to import readings from)
from cropduster.sensor_checks import REJECT_REASONS, Checked, ReadingValidator  # noqa: E402

__all__ += ["REJECT_REASONS", "Checked", "ReadingValidator"]
