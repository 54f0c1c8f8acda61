"""Fields from farm GIS files: ``field.file`` (KML/KMZ, ESRI shapefile via pyshp, GeoJSON) with
``field.name`` picking one feature, ``field.exclusions_from`` (no-spray zones) and
``field.water_from`` (water, grown by ``product.water_buffer_m`` with shapely in the field's local
metres, then a no-spray zone). Concave fields and holes are kept (a hole is also a no-spray zone).

A source is a feature name in ``field.file``, a file (every polygon in it), or ``FILE#NAME``.
Bad input is one ConfigError naming the key, the file, the feature and the problem: a file of
another kind, empty or self-intersecting geometry, a name that matches nothing.
"""

from __future__ import annotations

import io
import json
import math
import zipfile
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any
from xml.etree import ElementTree

import shapely
from shapely.geometry import MultiPolygon, Polygon, shape
from shapely.validation import explain_validity

from cropduster.config.checks import check_polygon
from cropduster.config.readers import MAX_SIDE_FILE_BYTES, missing_side_file
from cropduster.errors import ConfigError
from cropduster.geo import GeoOrigin

__all__ = ["GisFeature", "read_features", "FieldFromFile", "field_from_file", "GIS_KEYS"]

GIS_KEYS = ("file", "name", "exclusions_from", "water_from")  # [field] keys this module reads
_KML_NS = "{http://www.opengis.net/kml/2.2}"


@dataclass(frozen=True)
class GisFeature:
    """One named feature of a GIS file: its polygons' rings as WGS84 (lon, lat) tuples (each
    polygon an exterior ring then its holes)."""

    name: str
    polygons: tuple[tuple[tuple[tuple[float, float], ...], ...], ...]


@dataclass(frozen=True)
class FieldFromFile:
    """A field read from GIS files, in local metres: the polygon, its name, its no-spray zones
    (exclusions, holes and buffered water) and where each zone came from."""

    polygon: Polygon
    name: str
    no_spray: tuple[Polygon, ...]
    origins: tuple[str, ...]


class _Fail:
    """Raises the one-line error of one file: the key, the file, then the feature and problem."""

    def __init__(self, key: str, path: Path) -> None:
        """For the file at `path`, read for mission key `key`."""
        self.key, self.path = key, path

    def __call__(self, problem: str, feature: str | None = None) -> ConfigError:
        """The error for `problem` (of `feature` when one is named)."""
        where = f"feature {feature!r}: " if feature is not None else ""
        return ConfigError(self.key, str(self.path), f"{where}{problem}")


def _read_bytes(fail: _Fail) -> bytes:
    """The file's bytes (a regular file of at most MAX_SIDE_FILE_BYTES)."""
    p = fail.path
    if not p.is_file():
        raise fail(
            "cannot read: No such file or directory; " + missing_side_file(p)
            if not p.exists()
            else "not a regular file"
        )
    if p.stat().st_size > MAX_SIDE_FILE_BYTES:
        raise fail(f"larger than {MAX_SIDE_FILE_BYTES} bytes")
    return p.read_bytes()


def _lonlat(coords: Iterable[Sequence[float]], fail: _Fail, name: str) -> tuple[tuple[float, float], ...]:
    """A ring of (lon, lat) checked finite and in range."""
    out = []
    for c in coords:
        lon, lat = float(c[0]), float(c[1])
        if not (math.isfinite(lon) and math.isfinite(lat) and -180 <= lon <= 180 and -90 <= lat <= 90):
            raise fail(f"position {list(c)[:2]} is not lon/lat", name)
        out.append((lon, lat))
    return tuple(out)


def _kml_ring(el: ElementTree.Element | None, fail: _Fail, name: str) -> tuple[tuple[float, float], ...]:
    """The (lon, lat) ring of a KML LinearRing's <coordinates> ("lon,lat[,alt] ...")."""
    text = el.findtext(f".//{_KML_NS}coordinates") if el is not None else None
    if not text or not text.strip():
        raise fail("empty geometry (a ring without coordinates)", name)
    try:
        pts = [tuple(float(v) for v in tok.split(",")[:2]) for tok in text.split()]
    except ValueError:
        raise fail(f"bad coordinates {text.strip()[:40]!r}", name) from None
    if any(len(p) != 2 for p in pts):
        raise fail(f"bad coordinates {text.strip()[:40]!r}", name)
    return _lonlat(pts, fail, name)


def _read_kml(data: bytes, fail: _Fail) -> list[GisFeature]:
    """Every Placemark of a KML document that holds polygons (others are skipped)."""
    try:
        root = ElementTree.fromstring(data)
    except ElementTree.ParseError as exc:
        raise fail(f"not a KML file (not XML: {exc})") from None
    if not root.tag.endswith("kml"):
        raise fail(f"not a KML file (its root element is {root.tag!r})")
    out = []
    for i, pm in enumerate(root.iter(f"{_KML_NS}Placemark")):
        name = (pm.findtext(f"{_KML_NS}name") or f"placemark {i}").strip()
        polys = []
        for poly in pm.iter(f"{_KML_NS}Polygon"):
            outer = _kml_ring(poly.find(f"{_KML_NS}outerBoundaryIs"), fail, name)
            holes = tuple(_kml_ring(h, fail, name) for h in poly.findall(f"{_KML_NS}innerBoundaryIs"))
            polys.append((outer, *holes))
        if polys:
            out.append(GisFeature(name, tuple(polys)))
    return out


def _read_kmz(data: bytes, fail: _Fail) -> list[GisFeature]:
    """The KML inside a KMZ (zip): doc.kml, or its first .kml."""
    try:
        with zipfile.ZipFile(io.BytesIO(data)) as z:
            names = [n for n in z.namelist() if n.lower().endswith(".kml")]
            if not names:
                raise fail("not a KMZ file (the zip holds no .kml)")
            inner = "doc.kml" if "doc.kml" in names else names[0]
            return _read_kml(z.read(inner), fail)
    except zipfile.BadZipFile:
        raise fail("not a KMZ file (not a zip archive)") from None


def _geometry_rings(
    geom: Any, fail: _Fail, name: str
) -> tuple[tuple[tuple[tuple[float, float], ...], ...], ...]:
    """A GeoJSON-like geometry (Polygon or MultiPolygon) -> polygons of (lon, lat) rings."""
    try:
        g = shape(geom)
    except Exception as exc:  # shapely raises several kinds for bad GeoJSON geometry
        raise fail(f"bad geometry ({type(exc).__name__}: {str(exc)[:80]})", name) from None
    if g.is_empty:
        raise fail("empty geometry", name)
    if g.geom_type == "Polygon":
        parts = [g]
    elif g.geom_type == "MultiPolygon":
        parts = list(g.geoms)
    else:
        return ()
    return tuple(
        (_lonlat(p.exterior.coords, fail, name), *(_lonlat(r.coords, fail, name) for r in p.interiors))
        for p in parts
    )


def _read_geojson(data: bytes, fail: _Fail) -> list[GisFeature]:
    """The polygon features of a GeoJSON FeatureCollection, Feature or bare geometry."""
    try:
        doc = json.loads(data)
    except (ValueError, RecursionError) as exc:
        raise fail(f"not a GeoJSON file (not JSON: {str(exc)[:80]})") from None
    if not isinstance(doc, Mapping) or "type" not in doc:
        raise fail("not a GeoJSON file (no 'type')")
    feats = doc.get("features") if doc["type"] == "FeatureCollection" else [doc]
    if not isinstance(feats, list):
        raise fail("not a GeoJSON file ('features' is not a list)")
    out = []
    for i, f in enumerate(feats):
        if not isinstance(f, Mapping):
            raise fail(f"features[{i}] is not an object")
        props = f.get("properties") if f.get("type") == "Feature" else None
        name = str(props.get("name", f"features[{i}]")) if isinstance(props, Mapping) else f"features[{i}]"
        geom = f.get("geometry") if f.get("type") == "Feature" else f
        if geom is None:
            raise fail("empty geometry (null)", name)
        polys = _geometry_rings(geom, fail, name)
        if polys:
            out.append(GisFeature(name, polys))
    return out


def _read_shapefile(path: Path, fail: _Fail) -> list[GisFeature]:
    """The polygon shapes of an ESRI shapefile (pyshp); a record's NAME/name field names it."""
    import shapefile  # pyshp

    _read_bytes(fail)  # exists, regular, not too large
    try:
        with shapefile.Reader(str(path)) as r:
            fields = [f[0] for f in r.fields[1:]]
            key = next((k for k in fields if k.lower() == "name"), None)
            out = []
            for i, sr in enumerate(r.iterShapeRecords()):
                name = str(sr.record[key]) if key is not None else f"shape {i}"
                if sr.shape.shapeType == shapefile.NULL:
                    raise fail("empty geometry (a null shape)", name)
                polys = _geometry_rings(sr.shape.__geo_interface__, fail, name)
                if polys:
                    out.append(GisFeature(name, polys))
            return out
    except shapefile.ShapefileException as exc:
        raise fail(f"not a shapefile ({exc})") from None


_READERS: dict[str, Callable[[bytes, _Fail], list[GisFeature]]] = {
    ".kml": _read_kml,
    ".kmz": _read_kmz,
    ".geojson": _read_geojson,
    ".json": _read_geojson,
}


def read_features(key: str, path: Path) -> list[GisFeature]:
    """Every polygon feature of a GIS file, by its extension (.kml, .kmz, .shp, .geojson/.json)."""
    fail = _Fail(key, path)
    ext = path.suffix.lower()
    if ext == ".shp":
        feats = _read_shapefile(path, fail)
    elif ext in _READERS:
        feats = _READERS[ext](_read_bytes(fail), fail)
    else:
        raise fail("not a KML/KMZ, shapefile (.shp) or GeoJSON file (by its extension)")
    if not feats:
        raise fail("holds no polygon feature")
    return feats


def _local(feature: GisFeature, origin: GeoOrigin, fail: _Fail) -> Polygon | MultiPolygon:
    """A feature in the field's local metres, checked: not empty, not self-intersecting."""
    polys = []
    for rings in feature.polygons:
        local = [[origin.to_enu(lat, lon, origin.alt_m)[:2] for lon, lat in r] for r in rings]
        if any(len(r) < 4 for r in local):
            raise fail("empty geometry (a ring of fewer than 4 positions)", feature.name)
        p = Polygon(local[0], local[1:])
        if p.is_empty or p.area <= 0.0:
            raise fail("empty geometry (no area)", feature.name)
        if not p.is_valid:
            raise fail(f"self-intersecting ({explain_validity(p)})", feature.name)
        polys.append(shapely.normalize(p))
    return polys[0] if len(polys) == 1 else MultiPolygon(polys)


def _parts(g: Polygon | MultiPolygon) -> list[Polygon]:
    """The polygons of a polygon or multipolygon."""
    return list(g.geoms) if isinstance(g, MultiPolygon) else [g]


def _select(feats: list[GisFeature], name: str | None, fail: _Fail) -> list[GisFeature]:
    """The features named `name` (all when None); none is an error naming the ones there are."""
    if name is None:
        return feats
    hit = [f for f in feats if f.name == name]
    if not hit:
        there = ", ".join(repr(f.name) for f in feats[:8])
        raise fail(f"no feature of that name (the file holds {there})", name)
    return hit


def _sources(key: str, value: Any) -> list[str]:
    """A *_from key: a string or a list of strings."""
    items = [value] if isinstance(value, str) else value
    if not isinstance(items, list) or not all(isinstance(s, str) and s for s in items):
        raise ConfigError(key, value, "must be a feature name, a file, FILE#NAME, or a list of them")
    return items


def field_from_file(
    values: Mapping[str, Any], origin: GeoOrigin, resolve: Callable[[str, str], Path], water_buffer_m: float
) -> FieldFromFile:
    """[field] file/name/exclusions_from/water_from -> the field and its no-spray zones (local
    metres). `resolve(key, text)` makes a side-file path of a key's text."""
    path = resolve("field.file", values["file"])
    fail = _Fail("field.file", path)
    feats = read_features("field.file", path)
    name = values.get("name")
    if name is not None and not isinstance(name, str):
        raise ConfigError("field.name", name, "must be a string")
    chosen = _select(feats, name, fail)
    if len(chosen) != 1:
        names = ", ".join(repr(f.name) for f in chosen[:8])
        raise fail(f"field.name must pick one feature of {len(chosen)} ({names})", name)
    field_geom = _local(chosen[0], origin, fail)
    if isinstance(field_geom, MultiPolygon):
        raise fail("a field must be one polygon, not several", chosen[0].name)
    poly = check_polygon("field.file", field_geom)
    zones: list[Polygon] = [Polygon(h) for h in poly.interiors]
    origins = [f"{path.name}#{chosen[0].name} hole {i}" for i in range(len(zones))]
    for key, buffer in (("field.exclusions_from", 0.0), ("field.water_from", float(water_buffer_m))):
        for src in _sources(key, values.get(key.removeprefix("field."), [])):
            file_part, _, feat_name = src.partition("#")
            if feat_name or Path(file_part).suffix.lower() in (*_READERS, ".shp"):
                sp = resolve(key, file_part)
                sfail = _Fail(key, sp)
                picked = _select(read_features(key, sp), feat_name or None, sfail)
            else:  # a feature of field.file
                sp, sfail = path, _Fail(key, path)
                picked = _select(feats, src, sfail)
            for f in picked:
                for part in _parts(_local(f, origin, sfail)):
                    # mitred: a polygon as few-cornered as the water's, never short of the buffer
                    zone = part.buffer(buffer, join_style="mitre") if buffer > 0 else part
                    if not zone.intersects(poly):
                        continue  # water or an exclusion wholly away from the field
                    zones.append(shapely.normalize(zone))
                    origins.append(f"{sp.name}#{f.name}" + (f" + {buffer:g} m" if buffer > 0 else ""))
    return FieldFromFile(poly, chosen[0].name, tuple(zones), tuple(origins))
