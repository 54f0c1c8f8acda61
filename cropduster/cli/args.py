"""Argument parsing shared by the subcommands: the one-line-error parser, MISSION/--out/--set."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import NoReturn

__all__ = ["OneLineParser", "add_mission_arguments"]


class OneLineParser(argparse.ArgumentParser):
    """An ArgumentParser whose usage errors are one line, `PROG: error: MESSAGE`, and exit 2
    (no usage dump; `--help` is unchanged). Subparsers made from it are of the same class."""

    def error(self, message: str) -> NoReturn:
        """Exit 2 with the usage error as one line."""
        self.exit(2, f"{self.prog}: error: {' '.join(message.split())}\n")


def add_mission_arguments(p: argparse.ArgumentParser) -> None:
    """MISSION, --out and --set: shared by every command that runs a mission."""
    p.add_argument("mission", metavar="MISSION", help="mission file (TOML)")
    p.add_argument("--out", required=True, type=Path, metavar="DIR", help="output folder")
    p.add_argument(
        "--set",
        dest="overrides",
        action="append",
        default=[],
        metavar="KEY.PATH=VALUE",
        help="override a mission value (repeatable)",
    )
