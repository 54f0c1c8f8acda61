"""The demo mission two ways for the job tests: as bundled (a real job: [product], litres, the
farm's KML) and as it was in model units (no [product], the GeoJSON field), which must fly alike."""

from __future__ import annotations

import tomllib
from pathlib import Path
from typing import Any

from cropduster.config import Mission
from cropduster.config.loader import mission_from_dict

MISSIONS = Path(__file__).resolve().parents[1] / "missions"
DEMO = MISSIONS / "demo-field.toml"


def demo_tree() -> dict[str, Any]:
    """The bundled demo mission's TOML tree."""
    return tomllib.loads(DEMO.read_text())


def model_units_tree() -> dict[str, Any]:
    """The demo as a mission in model units: no [product]/[operator], payload 8 and spray cap 4
    written out, the field and its one no-spray zone from missions/fields/demo-field.geojson."""
    tree = demo_tree()
    del tree["product"], tree["operator"]
    for key in ("tank_l", "flow_calibration", "swath_m", "spray_pattern"):
        del tree["vehicles"][key]
    tree["vehicles"].update(payload=8.0, spray_max_rate=4.0)
    field = {
        k: v for k, v in tree["field"].items() if k not in ("file", "name", "exclusions_from", "water_from")
    }
    tree["field"] = {**field, "geojson": "fields/demo-field.geojson"}
    return tree


def model_units_demo(overrides: tuple[str, ...] = ()) -> Mission:
    """The demo mission in model units (model_units_tree) as a Mission."""
    return mission_from_dict(model_units_tree(), base=MISSIONS, overrides=overrides)
