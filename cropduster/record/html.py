"""``record.html``: the application record as one self-contained, printable page (no scripts,
no external files: the map is embedded as a base64 PNG)."""

from __future__ import annotations

import base64
import html
from pathlib import Path
from typing import Any

__all__ = ["render_html", "write_html"]

_STYLE = """
body { font-family: sans-serif; margin: 2em; color: #111; }
h1 { font-size: 1.4em; } h2 { font-size: 1.1em; margin-top: 1.4em; }
table { border-collapse: collapse; margin: 0.5em 0; }
th, td { border: 1px solid #999; padding: 0.25em 0.6em; text-align: left; }
th { background: #eee; } td.n { text-align: right; }
.finding { color: #a00; font-weight: bold; }
img { max-width: 100%; }
@media print { body { margin: 1cm; } img { page-break-inside: avoid; } }
"""


def _e(v: object) -> str:
    """Text made safe for HTML ("" for None)."""
    return html.escape("" if v is None else str(v))


def _rows(pairs: list[tuple[str, object]]) -> str:
    """Table rows of (heading, value) pairs."""
    return "".join(f"<tr><th>{_e(k)}</th><td>{_e(v)}</td></tr>" for k, v in pairs)


def render_html(rec: dict[str, Any], png: bytes | None) -> str:
    """The page for a record (see cropduster.record.record for its keys)."""
    u = rec["unit"]
    rate_u = "L/ha" if u == "L" else f"{u}/ha"
    wind = rec["wind"]
    wind_text = (
        wind
        if isinstance(wind, str)
        else (
            f"mean {wind['mean_speed_m_s']} m/s from {wind['mean_from_deg']} deg, max "
            f"{wind['max_speed_m_s']} m/s ({wind['samples']} samples, {wind['source']})"
        )
    )
    prod, app = rec["product"], rec["applicator"]
    job = _rows(
        [
            ("Field", f"{rec['field']['name']} ({rec['field']['area_ha']} ha)"),
            ("Product", prod["name"]),
            ("Registration", prod["registration"]),
            ("Label rate", "not given" if prod.get("rate_l_ha") is None else f"{prod['rate_l_ha']} L/ha"),
            ("Applicator", app["name"]),
            ("Certificate", app["certificate"]),
            ("Date (UTC)", rec["date_utc"]),
            ("Start", f"{rec['start_utc']} (local {rec['start_local']})"),
            ("End", f"{rec['end_utc']} (local {rec['end_local']})"),
            ("Tank", "not given" if rec.get("tank_l") is None else f"{rec['tank_l']} L"),
            ("Wind", wind_text),
        ]
    )
    totals = _rows(
        [
            ("Total applied", f"{rec['total_l']} {u}"),
            ("Treated area", f"{rec['treated_area_ha']} ha"),
            ("Mean rate", f"{rec['mean_l_ha']} {rate_u}"),
            ("Maximum rate (a cell)", f"{rec['max_l_ha']} {rate_u}"),
            ("Outside the field", f"{rec['outside_field_l']} {u}"),
            ("Inside no-spray zones", f"{rec['no_spray_l']} {u}"),
            (
                "Not on the map (telemetry gaps, position jumps; beyond the map)",
                f"{rec.get('unplaced_l', 0.0)} {u}; {rec.get('off_map_l', 0.0)} {u}",
            ),
            ("Flow from", rec["flow_source"]),
            ("Swath, map cell", f"{rec['swath_m']} m, {rec['cell_m']} m"),
        ]
    )
    drones = "".join(
        f"<tr><td>{_e(d['sysid'])}</td><td class=n>{_e(d['litres'])}</td><td class=n>{_e(d['sorties'])}"
        f"</td><td class=n>{_e(d['outside_field_l'])}</td><td class=n>{_e(d['no_spray_l'])}</td></tr>"
        for d in rec["drones"]
    )
    findings = "".join(f"<li class=finding>{_e(f)}</li>" for f in rec["findings"]) or "<li>none</li>"
    img = (
        ""
        if png is None
        else f'<img alt="as-applied map" src="data:image/png;base64,{base64.b64encode(png).decode()}">'
    )
    return (
        "<!DOCTYPE html>\n<html lang=en><head><meta charset=utf-8>"
        f"<title>Application record: {_e(rec['field']['name'])}</title><style>{_STYLE}</style></head><body>"
        f"<h1>Application record: {_e(rec['field']['name'])}, {_e(rec['date_utc'])}</h1>"
        f"<table>{job}</table><h2>Applied (measured from the vehicles' telemetry)</h2>"
        f"<table>{totals}</table><h2>Findings</h2><ul>{findings}</ul>"
        f"<h2>Drones</h2><table><tr><th>sysid</th><th>{_e(u)}</th><th>sorties</th><th>outside field</th>"
        f"<th>no-spray</th></tr>{drones}</table><h2>As-applied map</h2>{img}"
        f"<p>Planner {_e(rec['planner']['name'])} {_e(rec['planner']['version'])}; mission "
        f"{_e(rec['mission']['name'])}, sha256 {_e(rec['mission']['sha256'])}</p></body></html>\n"
    )


def write_html(path: str | Path, rec: dict[str, Any], png_path: str | Path | None) -> Path:
    """Render ``rec`` with the PNG at ``png_path`` embedded."""
    png = Path(png_path).read_bytes() if png_path is not None and Path(png_path).exists() else None
    p = Path(path)
    p.write_text(render_html(rec, png), encoding="utf-8")
    return p
