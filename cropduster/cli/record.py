"""`cropduster record RUN_DIR --mission M --out DIR`: the application record of a run directory
(record.json, record.html and the as-applied map's files), measured from the vehicles' tlogs."""

from __future__ import annotations

import argparse
import math
from pathlib import Path

from cropduster.cli.args import out_dir
from cropduster.config import load_mission

EXIT_OK = 0


def _cell(text: str) -> float:
    """The --cell-m value: metres in [0.1, 100]."""
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number of metres") from None
    if not (math.isfinite(v) and 0.1 <= v <= 100.0):
        raise argparse.ArgumentTypeError(f"{text!r}: must be in [0.1, 100] m")
    return v


def configure(p: argparse.ArgumentParser) -> None:
    """RUN_DIR, --mission, --out, --set and --cell-m."""
    p.add_argument(
        "run_dir",
        metavar="RUN_DIR",
        type=Path,
        help="a run directory holding the vehicles' vehicle-<sysid>.tlog",
    )
    p.add_argument("--mission", required=True, metavar="M", help="the mission file (TOML) flown")
    p.add_argument(
        "--out", type=out_dir, default=None, metavar="DIR", help="where the record goes (default RUN_DIR)"
    )
    p.add_argument(
        "--set",
        dest="overrides",
        action="append",
        default=[],
        metavar="KEY.PATH=VALUE",
        help="override a mission value (repeatable)",
    )
    p.add_argument(
        "--cell-m",
        type=_cell,
        default=2.0,
        metavar="M",
        help="the as-applied map's cell edge in metres (default 2)",
    )


def run(args: argparse.Namespace) -> int:
    """Write the record of RUN_DIR and print its one-line summary; bad input raises ConfigError."""
    from cropduster.record.record import find_tlogs, make_record  # the writers load matplotlib

    find_tlogs(args.run_dir)  # a bad run directory is named before the mission is read
    mission = load_mission(args.mission, overrides=args.overrides)
    out = args.out if args.out is not None else args.run_dir
    rec = make_record(args.run_dir, mission, out, cell_m=args.cell_m)
    u = rec["unit"]
    n = len(rec["findings"])
    flags = f"; {n} finding{'s' if n > 1 else ''} (record.json): {rec['findings'][0]}" if n else ""
    print(
        f"{rec['field']['name']}: {rec['total_l']:.4g} {u} on {rec['treated_area_ha']:.4g} ha, mean "
        f"{rec['mean_l_ha']:.4g} {u}/ha, max {rec['max_l_ha']:.4g} {u}/ha, outside the field "
        f"{rec['outside_field_l']:.4g} {u}, no-spray {rec['no_spray_l']:.4g} {u}{flags} -> {out}"
    )
    return EXIT_OK
