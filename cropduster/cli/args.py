"""Argument parsing shared by the subcommands: the one-line-error parser, MISSION/--out/--set."""

from __future__ import annotations

import argparse
import os
import tempfile
from pathlib import Path
from typing import NoReturn

__all__ = ["OneLineParser", "add_mission_arguments", "out_dir", "out_dir_problem"]


class OneLineParser(argparse.ArgumentParser):
    """An ArgumentParser whose usage errors are one line, `PROG: error: MESSAGE`, and exit 2
    (no usage dump; `--help` is unchanged). Subparsers made from it are of the same class."""

    def error(self, message: str) -> NoReturn:
        """Exit 2 with the usage error as one line."""
        self.exit(2, f"{self.prog}: error: {' '.join(message.split())}\n")


def add_mission_arguments(p: argparse.ArgumentParser) -> None:
    """MISSION, --out and --set: shared by every command that runs a mission."""
    p.add_argument("mission", metavar="MISSION", help="mission file (TOML)")
    p.add_argument("--out", required=True, type=out_dir, metavar="DIR", help="output folder")
    p.add_argument(
        "--set",
        dest="overrides",
        action="append",
        default=[],
        metavar="KEY.PATH=VALUE",
        help="override a mission value (repeatable)",
    )


def out_dir_problem(path: Path) -> str:
    """Why `path` cannot be an output folder ("" if it can), found without leaving anything
    behind: a probe file is written and flushed to disk in the folder, or, while it does not
    exist, in a scratch folder made in its nearest existing parent. So an existing file,
    /proc/..., a read-only place or a full disk is named before anything runs or connects."""
    if path.exists() and not path.is_dir():
        return "exists and is not a folder"
    parent = path
    while not parent.exists():
        parent = parent.parent
    if not parent.is_dir():
        return f"{parent} is not a folder"
    try:
        scratch = None if parent == path else tempfile.mkdtemp(prefix=".cropduster-probe-", dir=parent)
        try:
            with tempfile.NamedTemporaryFile(dir=scratch or path, prefix=".cropduster-probe-") as fh:
                fh.write(b"\0" * 4096)
                fh.flush()
                os.fsync(fh.fileno())
        finally:
            if scratch is not None:
                os.rmdir(scratch)
    except OSError as exc:
        return f"cannot write there: {exc.strerror or exc}"
    return ""


def out_dir(text: str) -> Path:
    """An argparse type for --out: a folder the command can write (`out_dir_problem`), refused
    in one line otherwise (exit 2)."""
    path = Path(text)
    if why := out_dir_problem(path):
        raise argparse.ArgumentTypeError(f"--out = {text!r}: {why}")
    return path
