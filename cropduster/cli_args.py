"""Argument helpers shared by the subcommands that run a mission (MISSION, --out, --set)."""

from __future__ import annotations

import argparse
from pathlib import Path

__all__ = ["add_mission_arguments"]


def add_mission_arguments(p: argparse.ArgumentParser) -> None:
    """MISSION, --out and --set: shared by every command that runs a mission."""
    p.add_argument("mission", metavar="MISSION", help="mission file (TOML)")
    p.add_argument("--out", required=True, type=Path, metavar="DIR", help="output folder")
    p.add_argument("--set", dest="overrides", action="append", default=[],
                   metavar="KEY.PATH=VALUE", help="override a mission value (repeatable)")
