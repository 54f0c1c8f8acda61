"""The application record of a run directory: ``record.json`` (machine-readable) and
``record.html`` (printable), beside the as-applied map's files (GeoJSON, shapefile, ISO 11783-10
TaskData, PNG) — what went where, measured from the vehicles' own telemetry.

``record.json`` keys: ``field`` {name, area_ha}; ``product`` {name, registration, rate_l_ha};
``applicator`` {name, certificate}; ``start_utc``/``end_utc`` (first and last spray-on sample;
the logs' span when nothing was sprayed) and the same in this computer's local time; ``unit``
("L", or "model amount" for a mission without a flow calibration) and ``flow_source``;
``total_l``, ``treated_area_ha`` (the area the spray-on swath swept), ``mean_l_ha`` (litres over
that area), ``max_l_ha`` (the fullest cell), ``outside_field_l``, ``no_spray_l``, ``off_map_l``
and ``unplaced_l`` (pumped but not on the map: cropduster.record.as_applied), ``dry_pump_l``
(the pump on with the tank empty: not litres, not in the total); ``drones``
[{sysid, litres, sorties, outside_field_l, no_spray_l}]; ``findings`` (one line per drone that
sprayed outside the field, in a no-spray zone, off the map or across a telemetry gap, and the
cells past the label's rate); ``wind`` ("not measured" unless the logs hold WIND); ``planner``
{name, version}; ``mission`` {name, sha256}.
"""

from __future__ import annotations

import json
import math
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np

from cropduster.errors import ConfigError
from cropduster.record.as_applied import CELL_M, AsApplied, build_as_applied
from cropduster.record.figure import plot_as_applied
from cropduster.record.flightlog import DroneLog, read_drone_log, tlog_sysid
from cropduster.record.gis_files import corner_lonlat, write_geojson, write_shapefile
from cropduster.record.html import write_html
from cropduster.record.job import Job, job_from_mission
from cropduster.record.taskdata import write_taskdata

__all__ = ["find_tlogs", "read_run", "record_dict", "make_record", "NOT_MEASURED"]

NOT_MEASURED = "not measured"


def find_tlogs(run_dir: str | Path) -> list[Path]:
    """The run directory's ``vehicle-<sysid>.tlog`` files, by sysid; one line if there are none."""
    d = Path(run_dir)
    if not d.is_dir():
        raise ConfigError("RUN_DIR", str(d), "no such directory" if not d.exists() else "not a directory")
    found = sorted(
        (p for p in d.iterdir() if p.is_file() and tlog_sysid(p) is not None),
        key=lambda p: tlog_sysid(p) or 0,
    )
    if not found:
        raise ConfigError("RUN_DIR", str(d), "holds no vehicle-<sysid>.tlog (the vehicles' telemetry logs)")
    return found


def read_run(run_dir: str | Path, job: Job) -> list[DroneLog]:
    """Every drone's log; one line if no log holds a position."""
    logs = [read_drone_log(p, job.pump_servo) for p in find_tlogs(run_dir)]
    if not any(len(log.t_s) for log in logs):
        raise ConfigError(
            "RUN_DIR", str(run_dir), "its tlogs hold no GLOBAL_POSITION_INT from their vehicles"
        )
    return logs


def _utc(t: float | None) -> str | None:
    """Wall seconds -> ISO 8601 UTC ("...Z"), None for None."""
    if t is None:
        return None
    return datetime.fromtimestamp(t, UTC).isoformat(timespec="seconds").replace("+00:00", "Z")


def _local(t: float | None) -> str | None:
    """Wall seconds -> ISO 8601 in this computer's time zone, None for None."""
    return None if t is None else datetime.fromtimestamp(t, UTC).astimezone().isoformat(timespec="seconds")


def _r(v: float, nd: int = 6) -> float:
    """A float rounded for the JSON."""
    return round(float(v), nd)


def _wind(applied: AsApplied) -> dict[str, Any] | str:
    """Mean and maximum wind speed and the mean direction it blows from, over every WIND."""
    rows = [d.wind for d in applied.drones if len(d.wind)]
    if not rows:
        return NOT_MEASURED
    w = np.vstack(rows)
    speed, frm = w[:, 1], np.radians(w[:, 2])
    east, north = float((speed * np.sin(frm)).sum()), float((speed * np.cos(frm)).sum())
    mean_from = math.degrees(math.atan2(east, north))
    return {
        "mean_speed_m_s": _r(speed.mean(), 3),
        "max_speed_m_s": _r(speed.max(), 3),
        "mean_from_deg": _r(mean_from % 360.0, 1),
        "samples": int(len(w)),
        "source": "the vehicles' WIND messages (their own estimate)",
    }


def _findings(applied: AsApplied, job: Job) -> list[str]:
    """One line per drone that sprayed where it should not, and the cells past the label."""
    u = applied.unit
    out = []
    for d in applied.drones:
        if d.outside_field_l > 0:
            out.append(f"drone {d.sysid}: {d.outside_field_l:.4g} {u} outside the field")
        if d.no_spray_l > 0:
            out.append(f"drone {d.sysid}: {d.no_spray_l:.4g} {u} inside no-spray zones")
        if d.off_map_l > 0:
            out.append(f"drone {d.sysid}: {d.off_map_l:.4g} {u} sprayed beyond the map")
        if d.dry_l > 0:
            out.append(f"drone {d.sysid}: pump on for {d.dry_l:.4g} {u} with the tank empty (not counted)")
        if d.unplaced_l > 0:
            out.append(
                f"drone {d.sysid}: {d.unplaced_l:.4g} {u} pumped across telemetry gaps or "
                "position jumps (not mapped)"
            )
    label = job.product.rate_l_ha
    if label is not None:
        over = int((applied.grid.l_ha > label).sum())
        if over:
            out.append(f"{over} cells above the label's {label:g} L/ha (max {applied.max_l_ha:.4g})")
    return out


def record_dict(applied: AsApplied, job: Job) -> dict[str, Any]:
    """The record as plain JSON data (see the module docstring for its keys)."""
    sprayed = [d for d in applied.drones if d.spray_start_wall_s is not None]
    if sprayed:
        start = min(d.spray_start_wall_s for d in sprayed)  # type: ignore[type-var]
        end = max(d.spray_end_wall_s for d in sprayed)  # type: ignore[type-var]
    else:
        starts = [d.log_start_wall_s for d in applied.drones if d.log_start_wall_s is not None]
        ends = [d.log_end_wall_s for d in applied.drones if d.log_end_wall_s is not None]
        start, end = (min(starts) if starts else None), (max(ends) if ends else None)
    label = job.product.rate_l_ha
    rec: dict[str, Any] = {
        "field": {"name": job.field_name, "area_ha": _r(job.field_area_ha, 4)},
        "product": {"name": job.product.name, "registration": job.product.registration, "rate_l_ha": label},
        "applicator": {"name": job.operator.name, "certificate": job.operator.certificate},
        "date_utc": (_utc(start) or "")[:10] or None,
        "start_utc": _utc(start),
        "end_utc": _utc(end),
        "start_local": _local(start),
        "end_local": _local(end),
        "unit": applied.unit,
        "flow_source": job.flow.source,
        "total_l": _r(applied.total_l),
        "treated_area_ha": _r(applied.treated_area_ha),
        "mean_l_ha": _r(applied.mean_l_ha, 4),
        "max_l_ha": _r(applied.max_l_ha, 4),
        "outside_field_l": _r(applied.outside_field_l),
        "no_spray_l": _r(applied.no_spray_l),
        "off_map_l": _r(applied.off_map_l),
        "unplaced_l": _r(applied.unplaced_l),
        "dry_pump_l": _r(sum(d.dry_l for d in applied.drones)),
        "cells_over_label": None if label is None else int((applied.grid.l_ha > label).sum()),
        "drones": [
            {
                "sysid": d.sysid,
                "litres": _r(d.litres),
                "sorties": d.sorties,
                "outside_field_l": _r(d.outside_field_l),
                "no_spray_l": _r(d.no_spray_l),
            }
            for d in applied.drones
        ],
        "findings": _findings(applied, job),
        "tank_l": job.tank_l,
        "wind": _wind(applied),
        "swath_m": job.swath_m,
        "cell_m": applied.grid.cell_m,
        "planner": {"name": "cropduster", "version": job.planner_version},
        "mission": {"name": job.mission_name, "sha256": job.mission_sha256},
    }
    return rec


def make_record(
    run_dir: str | Path, mission: Any, out: str | Path | None = None, cell_m: float = CELL_M
) -> dict[str, Any]:
    """Read the run's tlogs, build the as-applied map and write every file into ``out`` (the run
    directory by default); returns the record (``files`` lists what was written)."""
    job = mission if isinstance(mission, Job) else job_from_mission(mission)
    logs = read_run(run_dir, job)
    applied = build_as_applied(logs, job, cell_m)
    out = Path(run_dir if out is None else out)
    out.mkdir(parents=True, exist_ok=True)
    corners = corner_lonlat(applied.grid, job.origin)
    shp = write_shapefile(out / "as-applied.shp", applied, job.origin, corners)
    files = [
        write_geojson(out / "as-applied.geojson", applied, job.origin, corners),
        *(shp.with_suffix(ext) for ext in (".shp", ".shx", ".dbf", ".prj")),
        plot_as_applied(out / "as-applied.png", applied, job),
    ]
    taskdata = write_taskdata(out, applied, job)
    rec = record_dict(applied, job)
    rec["taskdata"] = (
        "TASKDATA/TASKDATA.XML"
        if taskdata is not None
        else "not written: no flow calibration (the map is in model units)"
    )
    if taskdata is not None:
        files.append(taskdata)
    files += [out / "record.json", out / "record.html"]
    rec["files"] = sorted(str(p.relative_to(out)) for p in files)
    (out / "record.json").write_text(json.dumps(rec, indent=1) + "\n")
    write_html(out / "record.html", rec, out / "as-applied.png")
    return rec
