"""The mission's sensor registry: the only sensor ids the planner accepts, each bound to its
surveyed position (local metres) and optionally to its own key.

Sources: ``sensors.mesh`` and ``sensors.csv`` register ids 0..N-1 in position order (the ids the
emulator's ground sensors report under); ``sensors.registry`` names a CSV with the header
``id,x_m,y_m`` (and an optional ``key`` column, hex) and one row per sensor. A drone's collocated
sensor (``drone-<sysid>``) moves with the drone, so it is registered without a position.
"""

from __future__ import annotations

import csv
import io
import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field

import numpy as np

from cropduster.sensors.auth import SensorKeys, parse_key
from cropduster.sensors.readings import ReadingError

__all__ = ["SensorRegistry", "read_registry"]


@dataclass(frozen=True, eq=False)
class SensorRegistry:
    """Registered ids -> index; ``positions_m[index]`` their positions (NaN row: a mobile
    sensor, bound to no position); ``keys`` the per-sensor keys the registry file carried."""

    ids: tuple[int | str, ...]
    positions_m: np.ndarray
    tolerance_m: float
    keys: SensorKeys = SensorKeys()
    _index: dict[int | str, int] = field(init=False, repr=False, default_factory=dict)

    def __post_init__(self) -> None:
        pos = np.asarray(self.positions_m, dtype=float).reshape(-1, 2)
        if len(pos) != len(self.ids):
            raise ReadingError("sensors.registry", len(pos), f"needs {len(self.ids)} positions")
        if len(set(self.ids)) != len(self.ids):
            dup = next(i for i in self.ids if self.ids.count(i) > 1)
            raise ReadingError("sensors.registry", dup, "a sensor id registered twice")
        pos.flags.writeable = False
        object.__setattr__(self, "positions_m", pos)
        object.__setattr__(self, "_index", {s: k for k, s in enumerate(self.ids)})

    @classmethod
    def from_positions(
        cls, positions_m: np.ndarray, tolerance_m: float, mobile: Iterable[str] = ()
    ) -> SensorRegistry:
        """Ids 0..N-1 at the mesh's or the CSV's positions, plus mobile ids (no position)."""
        pos = np.asarray(positions_m, dtype=float).reshape(-1, 2)
        extra = tuple(mobile)
        ids: tuple[int | str, ...] = (*range(len(pos)), *extra)
        all_pos = np.vstack([pos, np.full((len(extra), 2), math.nan)])
        return cls(ids, all_pos, tolerance_m)

    def __len__(self) -> int:
        return len(self.ids)

    def __contains__(self, sensor: object) -> bool:
        return sensor in self._index

    def slots(self, sensors: Sequence[object]) -> np.ndarray:
        """Each id's index in the registry, -1 for an unregistered one."""
        index = self._index
        return np.fromiter(
            (index.get(s, -1) if isinstance(s, int | str) else -1 for s in sensors),
            dtype=np.intp,
            count=len(sensors),
        )

    def misplaced(self, slots: np.ndarray, xy: np.ndarray) -> np.ndarray:
        """True where a registered reading's position is farther than the tolerance from its
        sensor's registered position (mobile sensors are never misplaced)."""
        out = np.zeros(len(slots), dtype=bool)
        known = slots >= 0
        if known.any():
            ref = self.positions_m[slots[known]]
            d = np.hypot(*(xy[known] - ref).T)
            out[known] = d > self.tolerance_m  # NaN (mobile) compares False
        return out


def read_registry(path: str, text: str, tolerance_m: float) -> SensorRegistry:
    """A registry CSV (header ``id,x_m,y_m`` with an optional ``key``); errors name the file,
    the row and the column."""
    rows = list(csv.reader(io.StringIO(text)))
    if not rows:
        raise ReadingError(path, "", "empty: needs the header id,x_m,y_m and one row per sensor")
    header = [h.strip() for h in rows[0]]
    if header[:3] != ["id", "x_m", "y_m"] or not set(header[3:]) <= {"key"}:
        raise ReadingError(f"{path}: header", ",".join(header), "must be id,x_m,y_m (and optionally key)")
    has_key = "key" in header
    ids: list[int | str] = []
    pos: list[tuple[float, float]] = []
    keys: dict[int | str, bytes] = {}
    for n, row in enumerate(rows[1:], 2):
        if not any(c.strip() for c in row):
            continue
        if len(row) != len(header):
            raise ReadingError(f"{path}: row {n}", ",".join(row), f"needs {len(header)} columns")
        sid = row[0].strip()
        if not sid:
            raise ReadingError(f"{path}: row {n}, id", sid, "must not be empty")
        sensor: int | str = int(sid) if sid.isdigit() else sid
        xy = []
        for col, text_v in zip(("x_m", "y_m"), row[1:3], strict=True):
            try:
                v = float(text_v)
            except ValueError:
                raise ReadingError(f"{path}: row {n}, {col}", text_v, "must be a number") from None
            if not math.isfinite(v):
                raise ReadingError(f"{path}: row {n}, {col}", text_v, "must be finite")
            xy.append(v)
        if sensor in ids:
            raise ReadingError(f"{path}: row {n}, id", sid, "a sensor id registered twice")
        ids.append(sensor)
        pos.append((xy[0], xy[1]))
        if has_key and row[3].strip():
            keys[sensor] = parse_key(row[3], f"{path}: row {n}, key")
    if not ids:
        raise ReadingError(path, "", "no sensors: needs one row per sensor")
    return SensorRegistry(tuple(ids), np.array(pos), tolerance_m, SensorKeys(keys))
