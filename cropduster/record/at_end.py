"""The application record at the end of a flight (`fly`, `demo`, `replay`): built from the run
directory's tlogs by cropduster.record.record.make_record, and the lines a command prints about
it. A flight that ends never fails on its record: a run it cannot be made of says why in one line.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from cropduster.errors import ConfigError

__all__ = ["record_at_end", "record_lines"]


def record_at_end(run_dir: str | Path, mission: Any) -> tuple[dict[str, Any] | None, str]:
    """(the record, or None when it could not be made; one line saying what was written or why not)."""
    from cropduster.record.record import make_record  # the writers load matplotlib

    try:
        rec = make_record(run_dir, mission)
    except (ConfigError, OSError) as exc:
        return None, f"application record: not written ({exc})"
    return rec, f"application record: record.json, record.html, as-applied.* -> {run_dir}"


def record_lines(rec: dict[str, Any], width: int = 44) -> list[str]:
    """The record's figures as aligned screen lines: litres, area, L/ha, where they went."""
    u = rec["unit"]

    def row(label: str, value: str) -> str:
        return f"    {label:<{width}}{value:>10}"

    lines = [
        f"  application record ({rec['product']['name']}, {u})",
        row(f"sprayed ({u})", f"{rec['total_l']:.2f}"),
        row("treated area (ha)", f"{rec['treated_area_ha']:.3f}"),
        row(f"mean / max rate ({u}/ha)", f"{rec['mean_l_ha']:.1f} / {rec['max_l_ha']:.1f}"),
        row(f"outside the field ({u})", f"{rec['outside_field_l']:.3f}"),
        row(f"in no-spray zones and water buffers ({u})", f"{rec['no_spray_l']:.3f}"),
    ]
    label = rec["product"].get("rate_l_ha")
    if label is not None:
        lines.append(row(f"cells above the label's {label:g} {u}/ha", f"{rec['cells_over_label']}"))
    lines += [
        row(f"drone {d['sysid']}: {u}, sorties", f"{d['litres']:.2f}, {d['sorties']}") for d in rec["drones"]
    ]
    return lines
