"""QGroundControl `.plan` JSON: writer and reader (docs/autopilot-notes.md#mission-files).

All three sections are always written (QGC refuses a file without any of them): `mission`
(version 2: SimpleItems with params[7], null = NaN, AltitudeMode 1 with frame 3,
plannedHomePosition [lat, lon, AMSL], firmwareType = MAV_AUTOPILOT), `geoFence` (version 2:
polygons with `inclusion`, each at version 1, no circles) and `rallyPoints` (version 2)."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

from cropduster.missionfiles.items import (
    FENCE_ACTION_RTL,
    FENCE_MARGIN_M,
    FIRMWARE,
    FRAME_RELATIVE,
    DroneMission,
    FencePolygon,
    MissionFileError,
    MissionItem,
    check_item,
)

__all__ = ["plan_document", "write_plan", "read_plan"]

VEHICLE_MULTIROTOR = 2  # MAV_TYPE_QUADROTOR, what QGC writes for a copter


def _num(v: float) -> float | None:
    """A param for JSON: NaN as null (QGC's 'unspecified')."""
    return None if math.isnan(v) else float(v)


def _item_json(seq: int, it: MissionItem) -> dict[str, Any]:
    """One SimpleItem of a .plan mission."""
    d: dict[str, Any] = {
        "type": "SimpleItem",
        "autoContinue": bool(it.autocontinue),
        "command": int(it.command),
        "doJumpId": seq,
        "frame": int(it.frame),
        "params": [_num(p) for p in it.params] + [_num(it.lat_deg), _num(it.lon_deg), _num(it.alt_m)],
    }
    if it.frame == FRAME_RELATIVE:
        d.update({"AltitudeMode": 1, "Altitude": float(it.alt_m), "AMSLAltAboveTerrain": None})
    return d


def plan_document(m: DroneMission) -> dict[str, Any]:
    """The .plan JSON tree of one drone mission."""
    return {
        "fileType": "Plan",
        "version": 1,
        "groundStation": "cropduster",
        "mission": {
            "version": 2,
            "firmwareType": FIRMWARE[m.autopilot],
            "vehicleType": VEHICLE_MULTIROTOR,
            "cruiseSpeed": float(m.cruise_speed_m_s),
            "hoverSpeed": float(m.cruise_speed_m_s),
            "globalPlanAltitudeMode": 1,
            "plannedHomePosition": [float(v) for v in m.home],
            "items": [_item_json(i, it) for i, it in enumerate(m.items, start=1)],
            # cropduster's own key (QGC ignores it), only for a dose per metre: CDG_DOSE_SPD
            **({"params": {"CDG_DOSE_SPD": float(m.dose_speed_m_s)}} if m.dose_speed_m_s > 0 else {}),
        },
        "geoFence": {
            "version": 2,
            "circles": [],
            # cropduster's own key (QGC ignores it): the FENCE_* parameters upload sets
            "params": {"FENCE_ACTION": int(m.fence_action), "FENCE_MARGIN": float(m.fence_margin_m)},
            "polygons": [
                {
                    "version": 1,
                    "inclusion": f.inclusion,
                    "polygon": [[float(a), float(b)] for a, b in f.vertices],
                }
                for f in m.fence
            ],
        },
        "rallyPoints": {"version": 2, "points": [[float(v) for v in p] for p in m.rally]},
    }


def write_plan(m: DroneMission, path: Path) -> Path:
    """Write the .plan file of one drone mission."""
    path.write_text(json.dumps(plan_document(m), indent=2, allow_nan=False) + "\n", encoding="utf-8")
    return path


def _get(tree: Any, key: str, kind: type | tuple[type, ...], path: Path, where: str) -> Any:
    """tree[key] of the expected JSON type; MissionFileError naming where otherwise."""
    if not isinstance(tree, dict) or key not in tree:
        raise MissionFileError(path, f"{where}.{key}" if where else key, None, "is required")
    v = tree[key]
    if not isinstance(v, kind) or isinstance(v, bool) and kind in (int, float, (int, float)):
        raise MissionFileError(
            path, f"{where}.{key}" if where else key, v, f"must be {getattr(kind, '__name__', 'a number')}"
        )
    return v


def _float(v: Any, path: Path, where: str) -> float:
    """A number of a .plan file (null is NaN); MissionFileError naming where otherwise."""
    if v is None:
        return math.nan
    if isinstance(v, bool) or not isinstance(v, int | float):
        raise MissionFileError(path, where, v, "must be a number or null")
    return float(v)


def _latlon(lat: float, lon: float, path: Path, where: str) -> None:
    """MissionFileError unless (lat, lon) is a latitude and longitude."""
    if not (abs(lat) <= 90 and abs(lon) <= 180):
        raise MissionFileError(path, where, [lat, lon], "not a latitude/longitude")


def read_plan(path: Path) -> DroneMission:
    """A .plan file (ours or QGroundControl's) -> DroneMission. Only SimpleItems are read (a
    survey or other ComplexItem must be converted in QGC first); errors name the item."""
    try:
        tree = json.loads(path.read_text(encoding="utf-8"))
    except json.JSONDecodeError as exc:
        raise MissionFileError(path, "file", f"line {exc.lineno}", f"not JSON: {exc.msg}") from None
    except (ValueError, RecursionError) as exc:  # > 4300-digit integers, nesting too deep
        raise MissionFileError(path, "file", str(path), f"not usable JSON: {type(exc).__name__}") from None
    if not isinstance(tree, dict) or tree.get("fileType") != "Plan":
        raise MissionFileError(
            path, "fileType", tree.get("fileType") if isinstance(tree, dict) else None, "must be 'Plan'"
        )
    for section in ("mission", "geoFence", "rallyPoints"):
        _get(tree, section, dict, path, "")
    mis = tree["mission"]
    fw = _get(mis, "firmwareType", int, path, "mission")
    autopilot = {v: k for k, v in FIRMWARE.items()}.get(fw, "ardupilot")
    home_v = _get(mis, "plannedHomePosition", list, path, "mission")
    if len(home_v) != 3:
        raise MissionFileError(path, "mission.plannedHomePosition", home_v, "must be [lat, lon, alt]")
    h = [_float(v, path, "mission.plannedHomePosition") for v in home_v]
    home = (h[0], h[1], h[2])
    _latlon(home[0], home[1], path, "mission.plannedHomePosition")
    items = []
    for i, raw in enumerate(_get(mis, "items", list, path, "mission")):
        where = f"mission.items[{i}]"
        if not isinstance(raw, dict):
            raise MissionFileError(path, where, raw, "must be an object")
        if raw.get("type") != "SimpleItem":
            raise MissionFileError(
                path,
                f"{where}.type",
                raw.get("type"),
                "only SimpleItem is supported (convert complex items in QGC)",
            )
        params = _get(raw, "params", list, path, where)
        if len(params) != 7:
            raise MissionFileError(path, f"{where}.params", params, "must have 7 entries")
        p = [_float(v, path, f"{where}.params[{k}]") for k, v in enumerate(params)]
        frame = _get(raw, "frame", int, path, where)
        if frame != 2 and not (math.isnan(p[4]) or math.isnan(p[5])):
            _latlon(p[4], p[5], path, f"{where}.params[4:6]")
        items.append(
            check_item(
                path,
                where,
                MissionItem(
                    command=_get(raw, "command", int, path, where),
                    frame=frame,
                    params=(p[0], p[1], p[2], p[3]),
                    lat_deg=p[4],
                    lon_deg=p[5],
                    alt_m=p[6],
                    autocontinue=bool(raw.get("autoContinue", True)),
                ),
            )
        )
    fence = []
    for i, poly in enumerate(
        _get(tree["geoFence"], "polygons", list, path, "geoFence") if "polygons" in tree["geoFence"] else []
    ):
        where = f"geoFence.polygons[{i}]"
        verts = _get(poly, "polygon", list, path, where)
        pts = []
        for k, v in enumerate(verts):
            if not (isinstance(v, list) and len(v) >= 2):
                raise MissionFileError(path, f"{where}.polygon[{k}]", v, "must be [lat, lon]")
            at = f"{where}.polygon[{k}]"
            lat, lon = _float(v[0], path, at), _float(v[1], path, at)
            _latlon(lat, lon, path, at)
            pts.append((lat, lon))
        if len(pts) < 3:
            raise MissionFileError(path, f"{where}.polygon", verts, "needs at least 3 vertices")
        fence.append(FencePolygon(tuple(pts), bool(poly.get("inclusion", True))))
    fp = tree["geoFence"].get("params", {})
    if not isinstance(fp, dict):
        raise MissionFileError(path, "geoFence.params", fp, "must be an object")
    action = fp.get("FENCE_ACTION", FENCE_ACTION_RTL)
    if not isinstance(action, int) or isinstance(action, bool) or not 0 <= action <= 6:
        raise MissionFileError(path, "geoFence.params.FENCE_ACTION", action, "must be 0..6")
    margin = _float(fp.get("FENCE_MARGIN", FENCE_MARGIN_M), path, "geoFence.params.FENCE_MARGIN")
    if not (math.isfinite(margin) and 0 <= margin <= 100):
        raise MissionFileError(path, "geoFence.params.FENCE_MARGIN", margin, "must be 0..100 m")
    mp = mis.get("params", {})
    if not isinstance(mp, dict):
        raise MissionFileError(path, "mission.params", mp, "must be an object")
    dose_speed = _float(mp.get("CDG_DOSE_SPD", 0.0), path, "mission.params.CDG_DOSE_SPD")
    if not (math.isfinite(dose_speed) and 0 <= dose_speed <= 100):
        raise MissionFileError(path, "mission.params.CDG_DOSE_SPD", dose_speed, "must be 0..100 m/s")
    rally: list[tuple[float, float, float]] = []
    for i, pt in enumerate(tree["rallyPoints"].get("points", [])):
        if not (isinstance(pt, list) and len(pt) == 3):
            raise MissionFileError(path, f"rallyPoints.points[{i}]", pt, "must be [lat, lon, alt]")
        r = [_float(v, path, f"rallyPoints.points[{i}]") for v in pt]
        _latlon(r[0], r[1], path, f"rallyPoints.points[{i}]")
        rally.append((r[0], r[1], r[2]))
    return DroneMission(
        home=home,
        items=items,
        fence=fence,
        rally=rally,
        autopilot=autopilot,
        cruise_speed_m_s=float(mis.get("cruiseSpeed", 5.0) or 5.0),
        source=str(path),
        fence_action=action,
        fence_margin_m=margin,
        dose_speed_m_s=dose_speed,
    )
