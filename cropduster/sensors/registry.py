"""The mission's sensor registry: the only sensor ids the planner accepts, each bound to its
surveyed position (local metres) and optionally to its own key.

Sources: ``sensors.mesh`` and ``sensors.csv`` register ids 0..N-1 in position order (the ids the
emulator's ground sensors report under); ``sensors.registry`` names a CSV with the header
``id,x_m,y_m`` (and an optional ``key`` column, hex) and one row per sensor. A drone's collocated
sensor (``drone-<sysid>``) moves with the drone, so it is registered without a position.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from cropduster.config import Mission
from cropduster.config.readers import read_text
from cropduster.config.registry_csv import parse_registry
from cropduster.errors import ConfigError
from cropduster.sensors.auth import SensorKeys, parse_key, read_keys
from cropduster.sensors.readings import ReadingError

__all__ = ["SensorRegistry", "drone_ids", "keys_for", "read_registry", "registry_for"]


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
    the row and the column (cropduster.config.registry_csv reads it)."""
    try:
        ids, pos, key_text = parse_registry(path, text)
    except ConfigError as exc:
        raise ReadingError(exc.key, exc.value, exc.reason) from None
    keys = {s: parse_key(k, f"{path}: row {ids.index(s) + 2}, key") for s, k in key_text.items()}
    return SensorRegistry(ids, pos, tolerance_m, SensorKeys(keys))


MAX_SYSID = 255  # MAVLink system ids are 1..255


def drone_ids(mission: Mission, sysids: Iterable[int] | None = None) -> tuple[str, ...]:
    """The collocated drone sensors' ids (``drone-<sysid>``) when the mission has them: the
    given system ids, else every MAVLink system id 1..255 (a bounded set, so a validator built
    before the links know their ids, as the estimator's is, accepts any team's drones)."""
    if not mission.sensors.collocated:
        return ()
    ids = range(1, MAX_SYSID + 1) if sysids is None else sysids
    return tuple(f"drone-{int(k)}" for k in ids)


def registry_for(mission: Mission, sysids: Iterable[int] | None = None) -> SensorRegistry:
    """The mission's registry: ``sensors.registry`` (its keys read from the file), else the
    mesh's or the CSV's positions as ids 0..N-1; the drones' own sensors as mobile ids."""
    s = mission.sensors
    tol = float(s.position_tolerance_m)
    mobile = drone_ids(mission, sysids)
    if s.registry is None:
        return SensorRegistry.from_positions(s.positions_m, tol, mobile)
    reg = read_registry(str(s.registry), read_text("sensors.registry", Path(s.registry), 64 * 2**20), tol)
    ids = (*reg.ids, *(m for m in mobile if m not in reg))
    pos = np.vstack([reg.positions_m, np.full((len(ids) - len(reg.ids), 2), math.nan)])
    return SensorRegistry(ids, pos, tol, reg.keys)


def keys_for(mission: Mission, registry: SensorRegistry) -> SensorKeys | None:
    """The keys every datagram must be signed with: ``sensors.keys`` (a keys file) and the
    registry's key column together (a sensor's own key first), or None when neither is given."""
    from_file = SensorKeys()
    if mission.sensors.keys is not None:
        path = str(mission.sensors.keys)
        from_file = read_keys(path, read_text("sensors.keys", Path(path), 64 * 2**20))
    per = {**from_file.per_sensor, **registry.keys.per_sensor}
    keys = SensorKeys(per, from_file.shared)
    return keys if keys else None
