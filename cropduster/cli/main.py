"""The `cropduster` command line: one subcommand per entry of COMMANDS.

Each command module gives a (configure, run) pair and is imported only when its command runs:
a planner started by `cropduster fly` loads neither the plots nor the in-process simulation.
No command module imports this one (shared arguments live in cropduster.cli.args), so the
imports form no cycle.

Bad input (a CropdusterError such as ConfigError: a malformed mission, a missing file, a bad
parameter) and bad options (`cropduster fly: error: unrecognized arguments: --bogus`) end
in one line on stderr and exit code 2, and so does an unreachable vehicle (a LinkError, also a
CropdusterError); an unreachable Dask scheduler (a ConnectionError) in one line and exit 1;
anything else is a bug: exit 1 with its traceback.

Logging is configured here and nowhere else (cropduster.cli.logs): WARNING and above on stderr
as bare lines; `-v`, given before or after the command (`cropduster -v demo` or
`cropduster demo -v`), adds INFO: the vehicles' STATUSTEXTs and link events; `-vv` DEBUG.
"""

from __future__ import annotations

import argparse
import importlib
import sys
import traceback
from collections.abc import Sequence
from dataclasses import dataclass

from cropduster import __version__
from cropduster.cli.args import OneLineParser
from cropduster.cli.logs import configure_logging
from cropduster.errors import CropdusterError

__all__ = ["Command", "COMMANDS", "build_parser", "main"]

EXIT_OK, EXIT_FAIL, EXIT_USAGE = 0, 1, 2


@dataclass(frozen=True)
class Command:
    """A subcommand: in module `cropduster.cli.<module>`, `configure(parser)` adds its
    arguments and `run(args)` returns the exit code (named, so imported when used)."""

    help: str
    module: str
    configure: str
    run: str

    def configure_parser(self, parser: argparse.ArgumentParser) -> None:
        """Add the command's arguments to its subparser."""
        getattr(importlib.import_module(f"cropduster.cli.{self.module}"), self.configure)(parser)

    def __call__(self, args: argparse.Namespace) -> int:
        """Run the command."""
        return int(getattr(importlib.import_module(f"cropduster.cli.{self.module}"), self.run)(args))


COMMANDS: dict[str, Command] = {
    "simulate": Command(
        "run a mission in the in-process closed loop (truth field, sensors, drones)",
        "simulate",
        "configure",
        "run",
    ),
    "sweep": Command(
        "run a grid of mission variants in parallel (local processes or a Dask cluster)",
        "sweep",
        "configure",
        "run",
    ),
    "plan": Command(
        "write pre-planned AUTO missions (.plan, QGC WPL 110, GeoJSON, KML) and plan-summary.json",
        "plan",
        "configure_plan",
        "run_plan",
    ),
    "upload": Command(
        "upload a mission file (mission, fence, rally) to a vehicle and verify it by download",
        "plan",
        "configure_upload",
        "run_upload",
    ),
    "start-mission": Command(
        "arm the vehicle and fly its uploaded mission in AUTO (MISSION_START on the ground)",
        "plan",
        "configure_start",
        "run_start",
    ),
    "prepare": Command(
        "put the on-board pump guard on each vehicle for a mission (upload, reboot, parameters)",
        "prepare",
        "configure",
        "run",
    ),
    "fly": Command(
        "fly a team of vehicles (ArduPilot or PX4) against live sensor readings",
        "fly",
        "configure_fly",
        "run_fly",
    ),
    "demo": Command(
        "start the emulator with the demo field's world and fly the whole mission on loopback",
        "demo",
        "configure",
        "run",
    ),
    "world": Command(
        "host the mission's truth world beside MAVLink vehicles, fed by their telemetry",
        "world",
        "configure",
        "run",
    ),
    "replay": Command(
        "recorded readings through the planner against the emulator's vehicles, simulated clock",
        "replay",
        "configure",
        "run",
    ),
    "record": Command(
        "the as-applied map and the application record of a run directory, from the vehicles' tlogs",
        "record",
        "configure",
        "run",
    ),
    "view": Command(
        "play a finished run directory in a browser (the live map, with a time slider)",
        "view",
        "configure",
        "run",
    ),
    "sensor-send": Command(
        "send signed ground-sensor readings (the reference sender of docs/sensors.md)",
        "sensor_send",
        "configure",
        "run",
    ),
}


VERBOSE_HELP = "show INFO: the vehicles' STATUSTEXTs and link events (-vv: DEBUG)"


def build_parser(only: str | None = None) -> argparse.ArgumentParser:
    """The `cropduster` parser: --version, -v, and one subparser per entry of COMMANDS, each
    with its arguments (only `only`'s when given: the others stay unimported)."""
    parser = OneLineParser(
        prog="cropduster", description="Crop-dusting drone teams against fractionally diffusing pests."
    )
    parser.add_argument("--version", action="version", version=f"cropduster {__version__}")
    parser.add_argument("-v", "--verbose", action="count", default=0, help=VERBOSE_HELP)
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for name, cmd in COMMANDS.items():
        p = sub.add_parser(name, help=cmd.help, description=cmd.help)
        if only is None or name == only:
            cmd.configure_parser(p)
        # after the command too; SUPPRESS keeps a -v given before it when none follows
        p.add_argument("-v", "--verbose", action="count", default=argparse.SUPPRESS, help=VERBOSE_HELP)
        p.set_defaults(_command=name, _parser=p)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point (console script `cropduster`); returns the process exit code."""
    argv = list(argv) if argv is not None else sys.argv[1:]
    parser = build_parser(_command_named(argv))
    try:
        args, extra = parser.parse_known_args(argv)
        if extra:  # named by the subcommand they were given to, not by the top-level parser
            args._parser.error(f"unrecognized arguments: {' '.join(extra)}")
    except SystemExit as exc:  # argparse: --help (0) or a one-line usage error (2)
        return int(exc.code or 0)
    configure_logging(getattr(args, "verbose", 0))
    try:
        return COMMANDS[args._command](args)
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


def _command_named(argv: Sequence[str]) -> str | None:
    """The command argv names: its first word that is not an option (the top-level options
    take no value), or None when that is not a command (the parser says so)."""
    word = next((a for a in argv if not a.startswith("-")), None)
    return word if word in COMMANDS else None


def _one_line(exc: BaseException) -> str:
    """An exception as one line: its text with the whitespace folded, or its type's name."""
    return " ".join(str(exc).split()) or type(exc).__name__
