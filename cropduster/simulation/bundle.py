"""A mission as data that travels: its TOML text plus the bytes of the side files it names
(`field.geojson`, `sensors.csv`), so a process that cannot see the mission's folder (a Dask
worker on another machine) rebuilds the same Mission in a scratch folder of its own."""

from __future__ import annotations

import tempfile
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

from cropduster.config import Mission, dumps_toml, loads_mission
from cropduster.config.frozen import thaw
from cropduster.errors import ConfigError

__all__ = ["SIDE_FILES", "MissionBundle"]

# (table, key) of every mission value that names a file the loader reads
SIDE_FILES: tuple[tuple[str, str], ...] = (("field", "geojson"), ("sensors", "csv"), ("weather", "csv"))


@dataclass(frozen=True)
class MissionBundle:
    """A mission's TOML text (overrides applied, side files named relatively) and the side files
    as (name, content) pairs. Picklable; `opened()` rebuilds the Mission anywhere."""

    text: str
    files: tuple[tuple[str, bytes], ...] = ()

    @classmethod
    def of(cls, mission: Mission) -> MissionBundle:
        """Bundle a loaded mission: its raw tree (as loaded, paths absolute) and its side files."""
        tree = thaw(mission.raw)
        tree["name"] = mission.name  # a mission from text has no file name to default to
        files = []
        for table, key in SIDE_FILES:
            sub = tree.get(table)
            if not isinstance(sub, dict) or key not in sub:
                continue
            path, name = Path(sub[key]), f"{table}.{key}"  # e.g. "field.geojson"
            try:
                files.append((name, path.read_bytes()))
            except OSError as exc:
                raise ConfigError(f"{table}.{key}", str(path), f"cannot read: {exc.strerror}") from None
            sub[key] = name
        return cls(dumps_toml(tree), tuple(files))

    @contextmanager
    def opened(self) -> Iterator[Mission]:
        """The Mission, loaded from a scratch folder holding the side files (removed on exit)."""
        with tempfile.TemporaryDirectory(prefix="cropduster-mission-") as d:
            for name, data in self.files:
                (Path(d) / name).write_bytes(data)
            yield loads_mission(self.text, base=d)
