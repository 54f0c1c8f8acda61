"""The `cropduster` command line: one subcommand per entry of COMMANDS.

Each command is a (help, configure, run) triple, imported lazily by module path so that a
command's heavy dependencies (pymavlink, dask) load only when it runs. Later commands (fly,
demo, replay, plan, upload) slot in by adding one entry. Bad input (a CropdusterError such as
ConfigError: a malformed mission, a missing file, a bad parameter) ends in a one-line
`cropduster: error: ...` on stderr and exit code 2; an unreachable service in a one-line
error and exit 1; anything else is a bug: exit 1 with its traceback.
"""

from __future__ import annotations

import argparse
import importlib
import sys
import traceback
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

from cropduster import __version__
from cropduster.errors import CropdusterError

__all__ = ["Command", "COMMANDS", "build_parser", "main"]

EXIT_OK, EXIT_FAIL, EXIT_USAGE = 0, 1, 2


@dataclass(frozen=True)
class Command:
    """A subcommand: `configure(parser)` adds its arguments, `run(args) -> exit code`.

    Both are 'module:function' strings, imported only when the command is used."""

    help: str
    configure: str
    run: str

    def load(self, which: str) -> Callable:
        mod, _, fn = getattr(self, which).partition(":")
        return getattr(importlib.import_module(mod), fn)


COMMANDS: dict[str, Command] = {
    "simulate": Command(
        "run a mission in the in-process closed loop (truth field, sensors, drones)",
        "cropduster.cli:configure_simulate",
        "cropduster.cli:run_simulate",
    ),
    "sweep": Command(
        "run a grid of mission variants in parallel (local processes or a Dask cluster)",
        "cropduster.sweep:configure",
        "cropduster.sweep:run",
    ),
    "plan": Command(
        "write pre-planned AUTO missions (.plan, QGC WPL 110, GeoJSON, KML) and plan-summary.json",
        "cropduster.missionfiles.commands:configure_plan",
        "cropduster.missionfiles.commands:run_plan",
    ),
    "upload": Command(
        "upload a mission file (mission, fence, rally) to a vehicle and verify it by download",
        "cropduster.missionfiles.commands:configure_upload",
        "cropduster.missionfiles.commands:run_upload",
    ),
    "start-mission": Command(
        "arm the vehicle and fly its uploaded mission in AUTO (MISSION_START on the ground)",
        "cropduster.missionfiles.commands:configure_start",
        "cropduster.missionfiles.commands:run_start",
    ),
    "fly": Command(
        "fly a team of vehicles (ArduPilot or PX4) against live sensor readings",
        "cropduster.service_cli:configure_fly",
        "cropduster.service_cli:run_fly",
    ),
    "demo": Command(
        "start the emulator with the demo field's world and fly the whole mission on loopback",
        "cropduster.demo:configure",
        "cropduster.demo:run",
    ),
    "replay": Command(
        "recorded readings through the planner against the emulator's vehicles, simulated clock",
        "cropduster.replay:configure",
        "cropduster.replay:run",
    ),
}


def add_mission_arguments(p: argparse.ArgumentParser) -> None:
    """MISSION, --out and --set: shared by every command that runs a mission."""
    p.add_argument("mission", metavar="MISSION", help="mission file (TOML)")
    p.add_argument("--out", required=True, type=Path, metavar="DIR", help="output folder")
    p.add_argument("--set", dest="overrides", action="append", default=[],
                   metavar="KEY.PATH=VALUE", help="override a mission value (repeatable)")


def configure_simulate(p: argparse.ArgumentParser) -> None:
    add_mission_arguments(p)
    p.add_argument("--no-control", action="store_true",
                   help="drones stay parked and never spray (the uncontrolled baseline)")
    p.add_argument("--no-baseline", action="store_true",
                   help="skip the extra uncontrolled run drawn in total.png")
    p.add_argument("--seed", type=int, default=None, help="sensor-noise seed (default run.seed)")


def run_simulate(args: argparse.Namespace) -> int:
    from cropduster.config import load_mission
    from cropduster.runner import run_simulation

    mission = load_mission(args.mission, overrides=args.overrides)
    s = run_simulation(mission, args.out, control=not args.no_control,
                       baseline=not args.no_baseline, seed=args.seed)
    print(f"{mission.name}: peak {s['peak']:.4g} at t={s['peak_t']:.2f} s, final {s['final']:.4g}"
          f" (final/peak {s['final_over_peak']:.3f}), sprayed {s['sprayed_total']:.3g}, killed "
          f"{s['killed_total']:.3g} -> {args.out}")
    return EXIT_OK


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="cropduster",
        description="Crop-dusting drone teams against fractionally diffusing pests.")
    parser.add_argument("--version", action="version", version=f"cropduster {__version__}")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for name, cmd in COMMANDS.items():
        p = sub.add_parser(name, help=cmd.help, description=cmd.help)
        cmd.load("configure")(p)
        p.set_defaults(_command=name)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point (console script `cropduster`); returns the process exit code."""
    parser = build_parser()
    try:
        args = parser.parse_args(list(argv) if argv is not None else None)
    except SystemExit as exc:  # argparse: --help (0) or a usage error (2)
        return int(exc.code or 0)
    try:
        return int(COMMANDS[args._command].load("run")(args))
    except CropdusterError as exc:  # bad input, raised on purpose (ConfigError, ...)
        print(f"cropduster: error: {_one_line(exc)}", file=sys.stderr)
        return EXIT_USAGE
    except ConnectionError as exc:  # e.g. an unreachable Dask scheduler
        print(f"cropduster: error: {_one_line(exc)}", file=sys.stderr)
        return EXIT_FAIL
    except KeyboardInterrupt:
        print("cropduster: interrupted", file=sys.stderr)
        return 130
    except Exception:  # a bug, not bad input: say where
        traceback.print_exc()
        print("cropduster: internal error (traceback above)", file=sys.stderr)
        return EXIT_FAIL


def _one_line(exc: BaseException) -> str:
    return " ".join(str(exc).split()) or type(exc).__name__
