"""The sensor registry file (``sensors.registry``, docs/sensors.md): a CSV with the header
``id,x_m,y_m`` and an optional ``key`` column, one row per sensor. Read here, at mission load, so
a bad file is one line naming the file, row and column; cropduster.sensors.registry binds it."""

from __future__ import annotations

import csv
import io
import math

import numpy as np

from cropduster.errors import ConfigError

__all__ = ["RegistryRows", "parse_registry"]

RegistryRows = tuple[tuple[int | str, ...], np.ndarray, dict[int | str, str]]


def sensor_id(text: str) -> int | str:
    """A registry or keys-file id: an integer when it is all digits, else the name."""
    text = text.strip()
    return int(text) if text.isdigit() else text


def parse_registry(path: str, text: str) -> RegistryRows:
    """(ids, positions (N, 2) in local metres, id -> key hex for the rows that carry one)."""
    try:
        rows = list(csv.reader(io.StringIO(text)))
    except csv.Error as exc:
        raise ConfigError(path, "", f"not CSV: {exc}") from None
    if not rows:
        raise ConfigError(path, "", "empty: needs the header id,x_m,y_m and one row per sensor")
    header = [h.strip() for h in rows[0]]
    if header[:3] != ["id", "x_m", "y_m"] or not set(header[3:]) <= {"key"} or len(header) > 4:
        raise ConfigError(f"{path}: header", ",".join(header), "must be id,x_m,y_m (and optionally key)")
    ids: list[int | str] = []
    seen: set[int | str] = set()
    pos: list[tuple[float, float]] = []
    keys: dict[int | str, str] = {}
    for n, row in enumerate(rows[1:], 2):
        if not any(c.strip() for c in row):
            continue
        if len(row) != len(header):
            raise ConfigError(f"{path}: row {n}", ",".join(row), f"needs {len(header)} columns")
        sid = row[0].strip()
        if not sid:
            raise ConfigError(f"{path}: row {n}, id", sid, "must not be empty")
        sensor = sensor_id(sid)
        xy = []
        for col, cell in zip(("x_m", "y_m"), row[1:3], strict=True):
            try:
                v = float(cell)
            except ValueError:
                raise ConfigError(f"{path}: row {n}, {col}", cell, "must be a number") from None
            if not math.isfinite(v):
                raise ConfigError(f"{path}: row {n}, {col}", cell, "must be finite")
            xy.append(v)
        if sensor in seen:
            raise ConfigError(f"{path}: row {n}, id", sid, "a sensor id registered twice")
        seen.add(sensor)
        ids.append(sensor)
        pos.append((xy[0], xy[1]))
        if len(row) > 3 and row[3].strip():
            keys[sensor] = row[3].strip()
    if not ids:
        raise ConfigError(path, "", "no sensors: needs one row per sensor")
    return tuple(ids), np.array(pos, dtype=float), keys
