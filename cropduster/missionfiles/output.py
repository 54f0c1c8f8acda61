"""Write a Plan to a folder: per drone (per sortie) .plan / .waypoints, per drone .geojson /
.kml, and plan-summary.json (distance, flight time, pesticide, sorties per drone; the
predicted pest reduction)."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from cropduster.errors import ConfigError
from cropduster.missionfiles import gis, qgc_plan, wpl
from cropduster.missionfiles.planning import Flight, Plan
from cropduster.missionfiles.schedule import land_s, rtl_s

__all__ = ["FORMATS", "parse_formats", "write_plan_files", "summary"]

FORMATS = ("plan", "wpl", "geojson", "kml")


def parse_formats(text: str) -> tuple[str, ...]:
    """'plan,wpl' -> ('plan', 'wpl'); ConfigError naming the unknown one."""
    names = tuple(s.strip() for s in text.split(",") if s.strip())
    for n in names:
        if n not in FORMATS:
            raise ConfigError("--format", n, f"unknown format; known: {', '.join(FORMATS)}")
    if not names:
        raise ConfigError("--format", text, "name at least one format")
    return names


def _stem(fl: Flight, k: int) -> str:
    """A file name stem: drone-N, with -sortie-K when the drone flies several."""
    return f"drone-{fl.index + 1}" + (f"-sortie-{k + 1}" if len(fl.sorties) > 1 else "")


def _flight_summary(plan: Plan, fl: Flight, files: list[str]) -> dict[str, Any]:
    """One drone's plan-summary.json entry: distance, time, pesticide, sorties, files."""
    alt = float(plan.mission.vehicles.altitude_m)
    dist = time = 0.0
    for k, s in enumerate(fl.sorties):
        landing = s.land_m is not None  # NAV_LAND at its refill station, at its last point
        back = 0.0 if landing else float(np.linalg.norm(s.xy_m[-1] - fl.start_m))
        out = float(np.linalg.norm(s.xy_m[0] - fl.start_m)) if k and not s.from_station else 0.0
        dist += s.length_m + back + out
        # the sortie's times are AUTO's, from MISSION_START (takeoff and transit included);
        # then RTL to the rally point at the start, or LAND, to disarmed
        # (docs/reference.md#pre-planned-missions)
        time += float(s.t_s[-1]) + (land_s(alt) if landing else rtl_s(back, alt))
    return {
        "drone": fl.index + 1,
        "sorties": len(fl.sorties),
        # each sortie's MISSION_START on the mission clock, whether it ends landed at the refill
        # station (a refill follows), and the seconds the closed loop queued for that refill
        "sortie_start_s": [float(s.start_s) for s in fl.sorties],
        "sortie_end": ["station" if s.land_m is not None else "rtl" for s in fl.sorties],
        "refill_queue_s": [float(s.queue_s) for s in fl.sorties if s.land_m is not None],
        "distance_m": dist,
        "flight_time_s": time,
        "pesticide": fl.released,
        "items": [len(m.items) for m in fl.missions],
        "safety_offs": fl.safety_offs,
        "killed_predicted": plan.prediction.get(f"killed_{fl.index}", 0.0),
        "files": files,
    }


def summary(plan: Plan, files: dict[int, list[str]]) -> dict[str, Any]:
    """plan-summary.json: every drone's entry and the predicted pest reduction."""
    m = plan.mission
    pr = plan.prediction
    released = sum(fl.released for fl in plan.flights)
    return {
        "mission": m.name,
        "pattern": plan.pattern,
        "autopilot": m.plan.autopilot,
        "spray_command": m.plan.spray,
        "tolerance_m": m.plan.tolerance_m,
        "pwm_levels": plan.levels,
        "t_end_s": float(m.run.t_end_s),
        "pesticide_total": released,
        "predicted": {
            "reduction": pr["reduction"],
            "amount_final": pr["amount_final"],
            "uncontrolled_amount_final": pr["uncontrolled_amount_final"],
            "killed": pr["killed"],
            "killed_per_pesticide": pr["killed"] / released if released > 0 else 0.0,
        },
        "closed_loop": {"amount_final": plan.closed_loop_amount_final, "sprayed": plan.closed_loop_sprayed},
        "notes": (
            "times are seconds after each sortie's MISSION_START (sortie_start_s on the "
            "mission clock); the prediction replays the planned flights on the truth field "
            "model with the quantised rates; a sortie after a station refill starts when the "
            "closed loop took off again (trip, queue and refill_s included), one after a tank "
            "break assumes no refill gap"
        ),
        "drones": [_flight_summary(plan, fl, files.get(fl.index, [])) for fl in plan.flights],
    }


def write_plan_files(
    plan: Plan, out: Path, formats: tuple[str, ...] = FORMATS, *, forecast: dict[str, Any] | None = None
) -> dict[str, Any]:
    """Write the chosen formats and plan-summary.json into `out` (with the survey's forecast
    report under "forecast" when planned --from-readings); returns the summary."""
    out.mkdir(parents=True, exist_ok=True)
    files: dict[int, list[str]] = {}
    for fl in plan.flights:
        names = files.setdefault(fl.index, [])
        for k, dm in enumerate(fl.missions):
            stem = _stem(fl, k)
            if "plan" in formats:
                names.append(qgc_plan.write_plan(dm, out / f"{stem}.plan").name)
            if "wpl" in formats:
                names.append(wpl.write_wpl(dm, out / f"{stem}.waypoints").name)
        stem = f"drone-{fl.index + 1}"
        if "geojson" in formats:
            names.append(gis.write_geojson(plan, fl, out / f"{stem}.geojson").name)
        if "kml" in formats:
            names.append(gis.write_kml(plan, fl, out / f"{stem}.kml").name)
    s = summary(plan, files)
    if forecast is not None:
        s["forecast"] = forecast
    (out / "plan-summary.json").write_text(json.dumps(s, indent=1) + "\n", encoding="utf-8")
    return s
