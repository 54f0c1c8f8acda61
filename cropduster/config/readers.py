"""Where field shapes and sensor positions come from besides the TOML itself: a GeoJSON file in
WGS84 lon/lat (converted to local metres by cropduster.geo), a CSV of sensor positions, or an
n x m mesh over the field."""

from __future__ import annotations

import csv
import json
import math
import os
import stat
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
import shapely
from shapely.geometry import Polygon

from cropduster.config.checks import check_polygon as _polygon
from cropduster.errors import ConfigError
from cropduster.geo import GeoOrigin

MAX_MISSION_BYTES = 16 * 2**20  # a mission TOML larger than this is refused unread
MAX_SIDE_FILE_BYTES = 64 * 2**20  # so is a GeoJSON or CSV side file larger than this


def read_text(key: str, path: Path, limit: int, *, side_file: bool = False) -> str:
    """The UTF-8 text of a regular file of at most ``limit`` bytes; anything else (a device such
    as /dev/zero, a FIFO, a directory, a larger file, invalid UTF-8) is a ConfigError naming
    ``key`` and the path. Opened non-blocking so a FIFO cannot hang the reader. A missing
    ``side_file`` (a mission's GeoJSON or CSV) names the folder it was looked for in."""
    try:
        fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK)
    except FileNotFoundError as exc:
        where = f"; {missing_side_file(path)}" if side_file else ""
        raise ConfigError(key, str(path), f"cannot read: {exc.strerror}{where}") from None
    except OSError as exc:
        raise ConfigError(key, str(path), f"cannot read: {exc.strerror}") from None
    try:
        st = os.fstat(fd)
        if not stat.S_ISREG(st.st_mode):
            raise ConfigError(key, str(path), "not a regular file")
        if st.st_size > limit:
            raise ConfigError(key, str(path), f"larger than {limit} bytes ({st.st_size})")
        with os.fdopen(fd, "rb", closefd=False) as fh:
            data = fh.read(limit + 1)
    except OSError as exc:
        raise ConfigError(key, str(path), f"cannot read: {exc.strerror}") from None
    finally:
        os.close(fd)
    if len(data) > limit:  # grew while we read it
        raise ConfigError(key, str(path), f"larger than {limit} bytes")
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise ConfigError(
            key, str(path), f"not UTF-8 text: byte 0x{data[exc.start]:02x} at offset {exc.start}"
        ) from None


def missing_side_file(path: Path) -> str:
    """Where a missing side file was looked for, and why there: a mission copied out of its
    folder without its side files is the usual cause."""
    return (
        f"looked for in {path.parent} (a relative path is taken from the mission file's "
        "folder: copy the mission's side files with it, or give an absolute path)"
    )


def read_geojson(key: str, path: Path, origin: GeoOrigin) -> tuple[Polygon, list[Polygon]]:
    """GeoJSON (WGS84 lon/lat) -> field polygon and no-spray zones in local metres.

    Accepts a Polygon geometry, a Feature, or a FeatureCollection whose polygons are the field
    (properties.role "field" or absent; exactly one) and no-spray zones (role "no-spray").
    """
    text = read_text(key, path, MAX_SIDE_FILE_BYTES, side_file=True)
    try:
        doc = json.loads(text)
    except json.JSONDecodeError as exc:
        raise ConfigError(key, str(path), f"not JSON: {exc.msg} at line {exc.lineno}") from None
    except (ValueError, RecursionError) as exc:  # > 4300-digit integers, nesting too deep
        raise ConfigError(
            key, str(path), f"not usable JSON: {type(exc).__name__}: {str(exc)[:100]}"
        ) from None

    def ring(geom: Any, where: str) -> Polygon:
        if not isinstance(geom, Mapping) or geom.get("type") != "Polygon":
            raise ConfigError(key, str(path), f"{where}: geometry must be a GeoJSON Polygon")
        coords = geom.get("coordinates")
        if not isinstance(coords, list) or not coords or not isinstance(coords[0], list):
            raise ConfigError(key, str(path), f"{where}: Polygon needs coordinates [[lon, lat], ...]")
        rings = []
        for r in coords:
            pts = []
            for c in r:
                if (
                    not isinstance(c, list)
                    or len(c) < 2
                    or not all(isinstance(v, int | float) and not isinstance(v, bool) for v in c)
                ):
                    raise ConfigError(key, str(path), f"{where}: bad position {c!r}")
                lon, lat = float(c[0]), float(c[1])
                if not (
                    math.isfinite(lon) and math.isfinite(lat) and -180 <= lon <= 180 and -90 <= lat <= 90
                ):
                    raise ConfigError(key, str(path), f"{where}: position {c!r} is not lon/lat")
                e, n, _ = origin.to_enu(lat, lon, origin.alt_m)
                pts.append((e, n))
            if len(pts) < 4:
                raise ConfigError(key, str(path), f"{where}: a ring needs at least 4 positions")
            rings.append(pts)
        poly = Polygon(rings[0], rings[1:])
        try:
            return _polygon(key, poly)
        except ConfigError as exc:
            raise ConfigError(key, str(path), f"{where}: {exc.reason}") from None

    if not isinstance(doc, Mapping):
        raise ConfigError(key, str(path), "GeoJSON must be an object")
    kind = doc.get("type")
    if kind == "Polygon":
        return ring(doc, "geometry"), []
    if kind == "Feature":
        return ring(doc.get("geometry"), "feature"), []
    if kind != "FeatureCollection" or not isinstance(doc.get("features"), list):
        raise ConfigError(key, str(path), "must be a Polygon, Feature or FeatureCollection")
    fields, zones = [], []
    for i, feat in enumerate(doc["features"]):
        if not isinstance(feat, Mapping) or feat.get("type") != "Feature":
            raise ConfigError(key, str(path), f"features[{i}] is not a Feature")
        props = feat.get("properties") or {}
        role = props.get("role", "field") if isinstance(props, Mapping) else "field"
        poly = ring(feat.get("geometry"), f"features[{i}]")
        if role == "field":
            fields.append(poly)
        elif role == "no-spray":
            zones.append(poly)
        else:
            raise ConfigError(
                key,
                str(path),
                f"features[{i}].properties.role {role!r} must be 'field' or 'no-spray'",
            )
    if len(fields) != 1:
        raise ConfigError(key, str(path), f"needs exactly one field polygon, found {len(fields)}")
    return fields[0], zones


def read_csv_positions(key: str, path: Path) -> np.ndarray:
    """CSV of sensor positions: columns x_m,y_m (a header row naming them is optional)."""
    text = read_text(key, path, MAX_SIDE_FILE_BYTES, side_file=True)
    try:
        rows = [r for r in csv.reader(text.splitlines()) if r and any(c.strip() for c in r)]
    except csv.Error as exc:  # e.g. a field over csv's size limit
        raise ConfigError(key, str(path), f"not CSV: {exc}") from None
    if rows and rows[0][0].strip().lower() in ("x", "x_m", "east_m"):
        rows = rows[1:]
    pts = []
    for i, r in enumerate(rows):
        try:
            x, y = float(r[0]), float(r[1])
        except (ValueError, IndexError):
            raise ConfigError(key, str(path), f"row {i + 1}: {','.join(r)!r} is not x_m,y_m") from None
        if not (math.isfinite(x) and math.isfinite(y)):
            raise ConfigError(key, str(path), f"row {i + 1}: not finite")
        pts.append((x, y))
    if not pts:
        raise ConfigError(key, str(path), "no positions")
    return np.array(pts, dtype=float)


def sensor_mesh(polygon: Polygon, n: int, m: int) -> np.ndarray:
    """n x m sensors evenly inside the polygon's bounding box, x_k = minx + k*W/(n+1), k = 1..n
    (the paper's 29 x 29 at k/30 in (0,1)^2), keeping those inside the polygon; x varies fastest.
    """
    minx, miny, maxx, maxy = polygon.bounds
    xs = minx + (maxx - minx) * np.arange(1, n + 1) / (n + 1)
    ys = miny + (maxy - miny) * np.arange(1, m + 1) / (m + 1)
    gx, gy = np.meshgrid(xs, ys, indexing="xy")
    pts = np.column_stack([gx.ravel(), gy.ravel()])
    inside: np.ndarray = pts[shapely.covers(polygon, shapely.points(pts))]  # shapely is untyped
    return inside
