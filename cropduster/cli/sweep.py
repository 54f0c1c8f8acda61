"""`cropduster sweep`: a grid of mission variants in parallel (local processes or a Dask
cluster: cropduster.simulation.sweep), one line per case."""

from __future__ import annotations

import argparse

from cropduster.cli.args import add_mission_arguments
from cropduster.errors import ConfigError
from cropduster.simulation.sweep import run_sweep


def configure(p: argparse.ArgumentParser) -> None:
    """`cropduster sweep`'s arguments."""
    add_mission_arguments(p)
    p.add_argument(
        "--param",
        action="append",
        default=[],
        required=True,
        metavar="KEY.PATH=V1,V2,...",
        help="a swept value list (repeatable: grid)",
    )
    p.add_argument("--workers", type=int, default=None, help="local worker processes")
    p.add_argument(
        "--scheduler",
        default=None,
        metavar="ADDRESS",
        help="Dask scheduler address (e.g. tcp://127.0.0.1:8786)",
    )
    p.add_argument("--no-control", action="store_true", help="run every case uncontrolled")


def run(args: argparse.Namespace) -> int:
    """Run `cropduster sweep` and print one line per case; exit code 0."""
    if args.workers is not None and args.workers < 1:
        raise ConfigError("--workers", args.workers, "must be >= 1")
    rows = run_sweep(
        args.mission,
        args.param,
        args.out,
        base=args.overrides,
        workers=args.workers,
        scheduler=args.scheduler,
        control=not args.no_control,
        progress=True,
    )
    for r in rows:
        print(
            f"{r['case']}: peak {r['peak']:.4g} final {r['final']:.4g} final/peak {r['final_over_peak']:.3f}"
        )
    print(f"{len(rows)} cases -> {args.out}/cases.csv, {args.out}/overlay.png")
    return 0
