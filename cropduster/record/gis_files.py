"""The as-applied map as GIS files in WGS84: ``as-applied.geojson`` (RFC 7946: a polygon per
sprayed cell with its ``l_ha``, and each drone's spray-on track) and the ESRI shapefile ``as-applied.shp``
with its ``.shx/.dbf/.prj`` (pyshp: a polygon per sprayed cell, fields ``l_ha`` and ``litres``).

Cell corners go from the field frame to WGS84 through cropduster.geo (the one place frames
change), once per corner of the lattice.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import shapefile

from cropduster.geo import GeoOrigin
from cropduster.record.as_applied import AppliedGrid, AsApplied

__all__ = ["corner_lonlat", "write_geojson", "write_shapefile", "WGS84_PRJ", "sprayed_cells"]

# ESRI's WKT for WGS84 geographic coordinates (what GIS programs expect in a .prj)
WGS84_PRJ = (
    'GEOGCS["GCS_WGS_1984",DATUM["D_WGS_1984",SPHEROID["WGS_1984",6378137.0,298.257223563]],'
    'PRIMEM["Greenwich",0.0],UNIT["Degree",0.0174532925199433]]'
)


def corner_lonlat(grid: AppliedGrid, origin: GeoOrigin) -> np.ndarray:
    """(ny + 1, nx + 1, 2) longitude, latitude of every cell corner."""
    ny, nx = grid.shape
    out = np.empty((ny + 1, nx + 1, 2))
    for j in range(ny + 1):
        y = grid.y0_m + j * grid.cell_m
        for i in range(nx + 1):
            lat, lon, _ = origin.to_geodetic(grid.x0_m + i * grid.cell_m, y, 0.0)
            out[j, i] = lon, lat
    return out


def sprayed_cells(grid: AppliedGrid) -> tuple[np.ndarray, np.ndarray]:
    """Row and column indices of the cells that received spray."""
    j, i = np.nonzero(grid.litres > 0)
    return j, i


def _ring(c: np.ndarray, j: int, i: int) -> list[tuple[float, float]]:
    """A cell's outline, clockwise from its south-west corner (the shapefile's outer-ring order;
    GeoJSON readers accept either)."""
    pts = [c[j, i], c[j + 1, i], c[j + 1, i + 1], c[j, i + 1], c[j, i]]
    return [(float(p[0]), float(p[1])) for p in pts]


def write_geojson(
    path: str | Path, applied: AsApplied, origin: GeoOrigin, corners: np.ndarray | None = None
) -> Path:
    """Sprayed cells (properties ``l_ha``, ``litres``, ``row``, ``col``) and spray-on tracks
    (a MultiLineString per drone, properties ``sysid``, ``litres``)."""
    grid = applied.grid
    c = corner_lonlat(grid, origin) if corners is None else corners
    lha = grid.l_ha
    feats: list[dict[str, Any]] = [
        {
            "type": "Feature",
            "geometry": {"type": "Polygon", "coordinates": [_ring(c, j, i)[::-1]]},
            "properties": {
                "kind": "cell",
                "l_ha": round(float(lha[j, i]), 4),
                "litres": float(grid.litres[j, i]),
                "row": int(j),
                "col": int(i),
            },
        }
        for j, i in zip(*sprayed_cells(grid), strict=True)
    ]
    for d in applied.drones:
        tracks = []
        for run in d.spray_tracks:
            ll = [origin.to_geodetic(float(x), float(y), 0.0) for x, y in run]
            tracks.append([(round(lon, 8), round(lat, 8)) for lat, lon, _ in ll])
        if tracks:
            feats.append(
                {
                    "type": "Feature",
                    "geometry": {"type": "MultiLineString", "coordinates": tracks},
                    "properties": {"kind": "spray-on track", "sysid": d.sysid, "litres": round(d.litres, 6)},
                }
            )
    fc = {"type": "FeatureCollection", "features": feats, "unit": applied.unit, "cell_m": grid.cell_m}
    p = Path(path)
    p.write_text(json.dumps(fc))
    return p


def write_shapefile(
    base: str | Path, applied: AsApplied, origin: GeoOrigin, corners: np.ndarray | None = None
) -> Path:
    """``base``.shp/.shx/.dbf/.prj: one polygon per sprayed cell, ``l_ha`` and ``litres``."""
    grid = applied.grid
    c = corner_lonlat(grid, origin) if corners is None else corners
    base = Path(base).with_suffix("")
    for ext in (".shp", ".shx", ".dbf", ".prj", ".cpg"):  # pyshp appends to files it finds
        base.with_suffix(ext).unlink(missing_ok=True)
    lha = grid.l_ha
    with shapefile.Writer(str(base), shapeType=shapefile.POLYGON) as w:
        w.field("l_ha", "N", size=18, decimal=6)
        w.field("litres", "N", size=18, decimal=9)
        w.field("row", "N", size=9, decimal=0)
        w.field("col", "N", size=9, decimal=0)
        for j, i in zip(*sprayed_cells(grid), strict=True):
            w.poly([_ring(c, j, i)])
            w.record(float(lha[j, i]), float(grid.litres[j, i]), int(j), int(i))
    base.with_suffix(".prj").write_text(WGS84_PRJ)
    return base.with_suffix(".shp")
