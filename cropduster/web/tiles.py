"""The optional basemap under the live map (``--web-tiles URL``): slippy-map tiles placed in the
field's local metres by the mission's ``field.origin``.

The page is drawn in local metres and needs no network; a user who has a tile server gives its
URL template (``http(s)://host/{z}/{x}/{y}.png``, Web Mercator, 256 px tiles) and the page's
browser fetches the tiles that cover the field's bounding box, at the zoom whose pixels are
about the page's (``CANVAS_PX``). Without the flag nothing here runs and no tile is asked for.
Each tile's edges are taken from its corners through cropduster.geo (the one place frames
change), as an axis-aligned rectangle in local metres: over a field of a few kilometres the
meridians' convergence tilts a tile by well under a pixel.
"""

from __future__ import annotations

import math
import re
import urllib.parse
from dataclasses import dataclass, field, replace
from typing import Any

from cropduster.geo import GeoOrigin

__all__ = [
    "Basemap",
    "TileView",
    "CANVAS_PX",
    "MAX_ZOOM",
    "basemap",
    "parse_tile_template",
    "tile_of",
    "tile_bounds_deg",
    "with_basemap",
]

CANVAS_PX = (600, 450)  # the page's map canvas (static/index.html), its margin 12 px a side
MARGIN_PX = 12
MAX_ZOOM = 19  # the deepest zoom common tile servers serve
EARTH_M = 2.0 * math.pi * 6378137.0  # the Web Mercator equator, metres
_PLACEHOLDER = re.compile(r"\{([^{}]*)\}")
MAX_LAT = 85.05112878  # Web Mercator's edge


@dataclass(frozen=True)
class TileView:
    """One tile: its URL and its edges in the field's local metres (west, south, east, north)."""

    z: int
    x: int
    y: int
    url: str
    x0_m: float
    y0_m: float
    x1_m: float
    y1_m: float


@dataclass(frozen=True)
class Basemap:
    """The tiles the page draws under the field (sent once, with the FieldView)."""

    template: str
    zoom: int
    tiles: list[TileView] = field(default_factory=list)


def parse_tile_template(text: str) -> str:
    """An http(s) URL template holding each of {z}, {x} and {y} and no other placeholder; a
    ValueError names what is wrong."""
    s = text.strip()
    parts = urllib.parse.urlsplit(s)
    if parts.scheme not in ("http", "https") or not parts.netloc:
        raise ValueError("must be an http:// or https:// URL template such as https://host/{z}/{x}/{y}.png")
    if any(c.isspace() or ord(c) < 32 for c in s):
        raise ValueError("must not hold spaces or control characters")
    names = _PLACEHOLDER.findall(s)
    missing = [f"{{{n}}}" for n in ("z", "x", "y") if n not in names]
    if missing:
        raise ValueError(f"must hold {{z}}, {{x}} and {{y}} (missing {', '.join(missing)})")
    other = sorted({f"{{{n}}}" for n in names} - {"{z}", "{x}", "{y}"})
    if other:
        raise ValueError(f"only {{z}}, {{x}} and {{y}} are filled in, not {', '.join(other)}")
    return s


def tile_of(lat_deg: float, lon_deg: float, z: int) -> tuple[int, int]:
    """The slippy-map tile (x, y) holding a WGS84 point at zoom z."""
    n = 2**z
    lat = math.radians(max(-MAX_LAT, min(MAX_LAT, lat_deg)))
    x = int(math.floor((lon_deg + 180.0) / 360.0 * n))
    y = int(math.floor((1.0 - math.asinh(math.tan(lat)) / math.pi) / 2.0 * n))
    return min(max(x, 0), n - 1), min(max(y, 0), n - 1)


def tile_bounds_deg(x: int, y: int, z: int) -> tuple[float, float, float, float]:
    """A tile's (south, west, north, east) edges in degrees."""
    n = 2**z

    def lat(yy: int) -> float:
        return math.degrees(math.atan(math.sinh(math.pi * (1.0 - 2.0 * yy / n))))

    return lat(y + 1), x / n * 360.0 - 180.0, lat(y), (x + 1) / n * 360.0 - 180.0


def zoom_for(origin: GeoOrigin, bounds_m: tuple[float, float, float, float]) -> int:
    """The zoom whose tile pixels are no coarser than the page's pixels over the field."""
    xmin, ymin, xmax, ymax = bounds_m
    w_px, h_px = CANVAS_PX[0] - 2 * MARGIN_PX, CANVAS_PX[1] - 2 * MARGIN_PX
    px_per_m = min(w_px / max(xmax - xmin, 1e-9), h_px / max(ymax - ymin, 1e-9))
    m_per_tile_px = EARTH_M * math.cos(math.radians(origin.lat_deg)) / 256.0  # at zoom 0
    z = math.ceil(math.log2(max(m_per_tile_px * px_per_m, 1.0)))
    return int(min(max(z, 0), MAX_ZOOM))


def basemap(template: str, origin: GeoOrigin, bounds_m: tuple[float, float, float, float]) -> Basemap:
    """The tiles covering the field's bounding box (local metres) at zoom_for, placed by origin."""
    z = zoom_for(origin, bounds_m)
    n = 2**z
    xmin, ymin, xmax, ymax = bounds_m
    at_w = [tile_of(*origin.to_geodetic(xmin, y, 0.0)[:2], z) for y in (ymin, ymax)]
    at_e = [tile_of(*origin.to_geodetic(xmax, y, 0.0)[:2], z) for y in (ymin, ymax)]
    x_w, x_e = min(t[0] for t in at_w), max(t[0] for t in at_e)
    if x_e < x_w:  # the field straddles the antimeridian: east of it, the tiles start again at 0
        x_e += n
    ys = [t[1] for t in (*at_w, *at_e)]
    tiles = []
    for ty in range(min(ys), max(ys) + 1):
        for tx in (k % n for k in range(x_w, x_e + 1)):
            south, west, north, east = tile_bounds_deg(tx, ty, z)
            mid_lat, mid_lon = (south + north) / 2.0, (west + east) / 2.0
            x0 = origin.to_enu(mid_lat, west, origin.alt_m)[0]
            x1 = origin.to_enu(mid_lat, east, origin.alt_m)[0]
            y0 = origin.to_enu(south, mid_lon, origin.alt_m)[1]
            y1 = origin.to_enu(north, mid_lon, origin.alt_m)[1]
            url = template.replace("{z}", str(z)).replace("{x}", str(tx)).replace("{y}", str(ty))
            tiles.append(TileView(z, tx, ty, url, round(x0, 2), round(y0, 2), round(x1, 2), round(y1, 2)))
    return Basemap(template, z, tiles)


def with_basemap(view: Any, mission: Any, template: str | None) -> Any:
    """The FieldView ``view`` with the basemap of ``template`` (unchanged when None); a
    ValueError when the mission has no field.origin to place tiles by."""
    if template is None:
        return view
    origin = mission.field.origin
    if origin is None:
        raise ValueError("needs the mission's field.origin (lat/lon) to place the tiles")
    return replace(view, basemap=basemap(template, origin, tuple(view.bounds)))
