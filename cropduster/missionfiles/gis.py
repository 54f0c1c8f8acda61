"""GeoJSON (for GIS) and KML (for Google Earth) views of a plan, per drone: the field, its
no-spray zones, the drone's Voronoi cell, its path per sortie and its spray-on segments.

GeoJSON is written with the `geojson` package (RFC 7946: [lon, lat], WGS84) and KML with
`simplekml`; every feature carries `role` (field, no-spray, cell, path, spray) and, for spray
segments, `level`, `rate` (model units) and `pwm`."""

from __future__ import annotations

from pathlib import Path

import geojson
import numpy as np
import simplekml
from shapely.geometry import Polygon

from cropduster.missionfiles.planning import Flight, Plan, field_origin

__all__ = ["layers", "write_geojson", "write_kml"]


def _lonlat(plan: Plan, xy: np.ndarray) -> list[tuple[float, float]]:
    """Local metres -> (lon, lat) pairs, GeoJSON's order."""
    o = field_origin(plan.mission)
    out = []
    for x, y in np.asarray(xy, dtype=float).reshape(-1, 2):
        lat, lon, _ = o.to_geodetic(float(x), float(y), 0.0)
        out.append((round(lon, 9), round(lat, 9)))
    return out


def _ring(plan: Plan, poly: Polygon) -> list[tuple[float, float]]:
    """A polygon's exterior as (lon, lat) pairs."""
    return _lonlat(plan, np.asarray(poly.exterior.coords))


def layers(plan: Plan, fl: Flight) -> list[tuple[str, str, list, dict]]:
    """(role, kind 'polygon'|'line', lon/lat coordinates, properties) of one drone's view."""
    f, p = plan.mission.field, plan.mission.plan
    out: list[tuple[str, str, list, dict]] = [("field", "polygon", _ring(plan, f.polygon), {})]
    out += [("no-spray", "polygon", _ring(plan, z), {"zone": k}) for k, z in enumerate(f.no_spray)]
    if (
        fl.index < len(plan.cells_m)
        and isinstance(plan.cells_m[fl.index], Polygon)
        and not plan.cells_m[fl.index].is_empty
    ):
        out.append(("cell", "polygon", _ring(plan, plan.cells_m[fl.index]), {}))
    cap = float(plan.mission.vehicles.spray_max_rate)
    for k, s in enumerate(fl.sorties, start=1):
        out.append(("path", "line", _lonlat(plan, s.xy_m), {"sortie": k}))
        j = 0
        while j < len(s.level):
            if s.level[j] == 0:
                j += 1
                continue
            e = j
            while e + 1 < len(s.level) and s.level[e + 1] == s.level[j]:
                e += 1
            lv = int(s.level[j])
            out.append(
                (
                    "spray",
                    "line",
                    _lonlat(plan, s.xy_m[j : e + 2]),
                    {
                        "sortie": k,
                        "level": lv,
                        "rate": lv / plan.levels * cap,
                        "pwm": p.pwm_off + round(lv * (p.pwm_full - p.pwm_off) / plan.levels),
                    },
                )
            )
            j = e + 1
    return out


def write_geojson(plan: Plan, fl: Flight, path: Path) -> Path:
    """Write one drone's view (field, zones, fence, flight, spray legs) as GeoJSON."""
    feats = []
    for role, kind, coords, props in layers(plan, fl):
        geom = geojson.Polygon([coords]) if kind == "polygon" else geojson.LineString(coords)
        feats.append(
            geojson.Feature(geometry=geom, properties={"role": role, "drone": fl.index + 1, **props})
        )
    fc = geojson.FeatureCollection(feats)
    if not fc.is_valid:
        raise ValueError(f"GeoJSON of drone {fl.index + 1} is not valid: {fc.errors()}")
    path.write_text(geojson.dumps(fc, indent=1) + "\n", encoding="utf-8")
    return path


_STYLE = {
    "field": ("ff00aa00", "2000aa00"),
    "no-spray": ("ff0000ff", "800000ff"),
    "cell": ("ffaaaaaa", "10ffffff"),
    "path": ("ffff8800", ""),
    "spray": ("ff00ffff", ""),
}


def write_kml(plan: Plan, fl: Flight, path: Path) -> Path:
    """Write the same view as KML, one folder per role."""
    kml = simplekml.Kml(name=f"{plan.mission.name} drone {fl.index + 1} ({plan.pattern})")
    alt = float(plan.mission.vehicles.altitude_m)
    folders: dict[str, simplekml.Folder] = {}
    for role, kind, coords, props in layers(plan, fl):
        folder = folders.setdefault(role, kml.newfolder(name=role))
        label = f"{role} " + " ".join(
            f"{k}={v:g}" if isinstance(v, float) else f"{k}={v}" for k, v in props.items()
        )
        line, fill = _STYLE[role]
        if kind == "polygon":
            g = folder.newpolygon(name=label.strip(), outerboundaryis=coords)
            g.style.polystyle.color = fill
        else:
            g = folder.newlinestring(name=label.strip(), coords=[(x, y, alt) for x, y in coords])
            g.altitudemode = simplekml.AltitudeMode.relativetoground
        g.style.linestyle.color = line
        g.style.linestyle.width = 4 if role == "spray" else 2
    kml.save(str(path))
    return path
