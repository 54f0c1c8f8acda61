"""`cropduster simulate`: one mission in the in-process closed loop, to its folder of outputs."""

from __future__ import annotations

import argparse

from cropduster.cli.args import add_mission_arguments
from cropduster.config import load_mission
from cropduster.refills import refills_text
from cropduster.simulation.runner import run_simulation

EXIT_OK = 0


def configure(p: argparse.ArgumentParser) -> None:
    """The options of `cropduster simulate`."""
    add_mission_arguments(p)
    p.add_argument(
        "--no-control",
        action="store_true",
        help="drones stay parked and never spray (the uncontrolled baseline)",
    )
    p.add_argument(
        "--no-baseline", action="store_true", help="skip the extra uncontrolled run drawn in total.png"
    )
    p.add_argument("--seed", type=int, default=None, help="sensor-noise seed (default run.seed)")


def run(args: argparse.Namespace) -> int:
    """Run the mission in process and write its outputs; exit 0."""
    mission = load_mission(args.mission, overrides=args.overrides)
    s = run_simulation(
        mission, args.out, control=not args.no_control, baseline=not args.no_baseline, seed=args.seed
    )
    print(
        f"{mission.name}: peak {s['peak']:.4g} at t={s['peak_t']:.2f} s, final {s['final']:.4g}"
        f" (final/peak {s['final_over_peak']:.3f}), sprayed {s['sprayed_total']:.3g}, killed "
        f"{s['killed_total']:.3g} -> {args.out}"
    )
    if line := refills_text(s):  # per drone: refills and the time it waited for the station
        print(line)
    return EXIT_OK
