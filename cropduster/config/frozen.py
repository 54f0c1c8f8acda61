"""Read-only, picklable trees: a mission's raw TOML tree and its control parameters are frozen
(FrozenMapping, tuples) so specs stay immutable and can be sent to worker processes."""

from __future__ import annotations

from collections.abc import Iterator, Mapping
from typing import Any


class FrozenMapping(Mapping[str, Any]):
    """A read-only, picklable mapping (MappingProxyType cannot be pickled)."""

    __slots__ = ("_data",)
    _data: dict[str, Any]

    def __init__(self, data: Mapping[str, Any] | tuple[()] = ()) -> None:
        object.__setattr__(self, "_data", dict(data))

    def __getitem__(self, key: str) -> Any:
        return self._data[key]

    def __iter__(self) -> Iterator[str]:
        return iter(self._data)

    def __len__(self) -> int:
        return len(self._data)

    def __repr__(self) -> str:
        return f"FrozenMapping({self._data!r})"

    def __setattr__(self, name: str, value: Any) -> None:
        raise AttributeError("FrozenMapping is read-only")

    def __reduce__(self) -> tuple[type[FrozenMapping], tuple[dict[str, Any]]]:
        return (FrozenMapping, (self._data,))


def thaw(value: Any) -> Any:
    """A deep mutable copy: mappings -> dicts, tuples/lists -> lists."""
    if isinstance(value, Mapping):
        return {k: thaw(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [thaw(v) for v in value]
    return value


def deep_freeze(value: Any) -> Any:
    """Nested dicts -> FrozenMapping, lists -> tuples (the mission's raw tree stays read-only)."""
    if isinstance(value, Mapping):
        return FrozenMapping({k: deep_freeze(v) for k, v in value.items()})
    if isinstance(value, list | tuple):
        return tuple(deep_freeze(v) for v in value)
    return value
