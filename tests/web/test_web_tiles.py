"""`--web-tiles URL`: the template checked in one line (exit 2) before anything runs, and the tiles
the page is told to fetch: the slippy-map tiles (computed here from the OpenStreetMap formula)
that cover the field's bounding box, each placed at its edges in local metres, at the zoom
whose pixels match the page's. The browser's own requests: tests/web/test_web_tiles_browser.py."""

from __future__ import annotations

import math

import pytest

from cropduster.cli.live import field_with_tiles
from cropduster.cli.main import main
from cropduster.config import load_mission
from cropduster.errors import ConfigError
from cropduster.estimator.evaluation import square_mission
from cropduster.web.state import field_view, to_json
from cropduster.web.tiles import CANVAS_PX, MARGIN_PX, parse_tile_template
from tests.web.test_web_fixture import FIXTURE, MISSION

TEMPLATE = "http://127.0.0.1:9/t/{z}/{x}/{y}.png"
R_EARTH = 6378137.0


def _slippy(lat: float, lon: float, z: int) -> tuple[int, int]:
    """The OpenStreetMap wiki's tile numbers of a point (written out here, independently)."""
    n = 2.0**z
    x = int((lon + 180.0) / 360.0 * n)
    y = int(
        (1.0 - math.log(math.tan(math.radians(lat)) + 1.0 / math.cos(math.radians(lat))) / math.pi) / 2.0 * n
    )
    return x, y


def _radii(lat: float) -> tuple[float, float]:
    """WGS84's meridian and prime-vertical radii of curvature at a latitude (metres)."""
    e2 = 6.69437999014e-3
    w = 1.0 - e2 * math.sin(math.radians(lat)) ** 2
    return R_EARTH * (1.0 - e2) / w**1.5, R_EARTH / math.sqrt(w)


def _local(origin, lat: float, lon: float) -> tuple[float, float]:
    """East and north metres of a point from the origin, by the radii of curvature there (a
    field is small enough that the plane's curvature is below a millimetre)."""
    m, n = _radii(origin.lat_deg)
    east = math.radians(lon - origin.lon_deg) * n * math.cos(math.radians(origin.lat_deg))
    return east, math.radians(lat - origin.lat_deg) * m


BAD = [
    ("ftp://tiles.example/{z}/{x}/{y}.png", "http:// or https://"),
    ("tiles.example/{z}/{x}/{y}.png", "http:// or https://"),
    ("https:///{z}/{x}/{y}.png", "http:// or https://"),
    ("https://tiles.example/{z}/{x}.png", "missing {y}"),
    ("https://tiles.example/tile.png", "missing {z}, {x}, {y}"),
    ("https://{s}.tiles.example/{z}/{x}/{y}.png", "not {s}"),
    ("https://tiles.example/{z}/{x}/{y}.png?k=a b", "spaces"),
]


@pytest.mark.parametrize(("text", "why"), BAD)
def test_a_bad_template_is_one_line_naming_it_and_exit_2(text, why, capsys, tmp_path):
    for argv in (
        ["view", str(FIXTURE), "--web-tiles", text],
        ["fly", str(MISSION), "--vehicle", "tcp:127.0.0.1:9", "--sensors", "udp:127.0.0.1:9"]
        + ["--out", str(tmp_path / "run"), "--web", "0", "--web-tiles", text],
    ):
        assert main(argv) == 2
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and "--web-tiles" in err and repr(text) in err and why in err, err
    assert not (tmp_path / "run").exists()  # refused before anything ran


def test_good_templates_pass_and_a_mission_without_an_origin_is_refused():
    for t in (TEMPLATE, "https://tile.openstreetmap.org/{z}/{x}/{y}.png", "https://h/{y}/{x}/{z}?key=K"):
        assert parse_tile_template(t) == t
    m = square_mission(scale=100.0, ts=100.0, width=1.0, height=0.5, period=0.02, noise=0.1, nx=20, mesh=4)
    assert m.field.origin is None
    with pytest.raises(ConfigError, match=r"--web-tiles = .*field\.origin"):
        field_with_tiles(m, TEMPLATE)
    assert field_with_tiles(m, None) == field_view(m)  # no flag: no basemap, nothing asked of it
    assert field_view(m).basemap is None


def expected_tiles(mission_path) -> tuple[int, set[tuple[int, int]]]:
    """The zoom (a tile pixel no coarser than a page pixel, at most 19) and the tiles (x, y) that
    any point of the mission field's bounding box falls in, worked out here."""
    mission = load_mission(mission_path)
    origin = mission.field.origin
    xmin, ymin, xmax, ymax = mission.field.polygon.bounds
    px_per_m = min(
        (CANVAS_PX[0] - 2 * MARGIN_PX) / (xmax - xmin), (CANVAS_PX[1] - 2 * MARGIN_PX) / (ymax - ymin)
    )
    equator_px = 2 * math.pi * R_EARTH * math.cos(math.radians(origin.lat_deg)) / 256  # m, zoom 0
    zoom = next(z for z in range(20) if equator_px / 2**z <= 1 / px_per_m or z == 19)
    m, nv = _radii(origin.lat_deg)
    north, east = math.degrees(1.0 / m), math.degrees(1.0 / (nv * math.cos(math.radians(origin.lat_deg))))
    lats = [origin.lat_deg + y * north for y in (ymin, ymax)]
    lons = [origin.lon_deg + x * east for x in (xmin, xmax)]
    corners = [_slippy(la, lo, zoom) for la in lats for lo in lons]
    xs, ys = [c[0] for c in corners], [c[1] for c in corners]
    return zoom, {(x, y) for x in range(min(xs), max(xs) + 1) for y in range(min(ys), max(ys) + 1)}


def test_the_tiles_cover_the_field_at_the_pages_resolution_placed_by_the_origin():
    mission = load_mission(MISSION)
    origin = mission.field.origin
    view = field_with_tiles(mission, TEMPLATE)
    bm = view.basemap
    xmin, ymin, xmax, ymax = view.bounds
    zoom, want = expected_tiles(MISSION)
    assert bm.zoom == zoom
    assert {(t.x, t.y) for t in bm.tiles} == want and len(bm.tiles) == len(want) >= 2
    n = 2.0**bm.zoom
    for t in bm.tiles:
        assert t.z == bm.zoom and t.url == f"http://127.0.0.1:9/t/{t.z}/{t.x}/{t.y}.png"
        # its edges where its corners are in local metres (within 3 cm; the page draws ~3 px a metre)
        lon_w, lon_e = t.x / n * 360 - 180, (t.x + 1) / n * 360 - 180
        lat_n = math.degrees(math.atan(math.sinh(math.pi * (1 - 2 * t.y / n))))
        lat_s = math.degrees(math.atan(math.sinh(math.pi * (1 - 2 * (t.y + 1) / n))))
        (w, s), (e, nn) = _local(origin, lat_s, lon_w), _local(origin, lat_n, lon_e)
        for got, exp in ((t.x0_m, w), (t.y0_m, s), (t.x1_m, e), (t.y1_m, nn)):
            assert got == pytest.approx(exp, abs=0.03)
    # together they cover the bounding box, and each of them reaches into it
    assert min(t.x0_m for t in bm.tiles) <= xmin and max(t.x1_m for t in bm.tiles) >= xmax
    assert min(t.y0_m for t in bm.tiles) <= ymin and max(t.y1_m for t in bm.tiles) >= ymax
    for t in bm.tiles:
        assert t.x0_m < xmax and t.x1_m > xmin and t.y0_m < ymax and t.y1_m > ymin
    assert '"basemap":{"template":"http://127.0.0.1:9/t/{z}/{x}/{y}.png"' in to_json("field", view)


def test_a_field_on_the_antimeridian_gets_the_tiles_either_side_of_it():
    """A field 200 m wide centred on 180° E: the tiles at the east end of zoom z's row and at its
    start, side by side in local metres (not the whole row between them)."""
    from cropduster.geo import GeoOrigin
    from cropduster.web.tiles import basemap

    origin = GeoOrigin(-17.0, 179.999)  # the field runs 106 m west and 106 m east of 180°
    m, nv = _radii(origin.lat_deg)
    span = 0.002 * math.pi / 180 * nv * math.cos(math.radians(origin.lat_deg))
    bm = basemap(TEMPLATE, origin, (0.0, 0.0, span, 150.0))
    n = 2**bm.zoom
    xs = sorted({t.x for t in bm.tiles})
    assert xs[0] == 0 and xs[-1] == n - 1 and len(xs) <= 6
    assert len(bm.tiles) == len(xs) * len({t.y for t in bm.tiles})
    row = sorted((t for t in bm.tiles if t.y == bm.tiles[0].y), key=lambda t: t.x0_m)
    for a, b in zip(row, row[1:], strict=False):  # edge to edge across the seam
        assert b.x0_m == pytest.approx(a.x1_m, abs=0.05)
