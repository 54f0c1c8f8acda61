"""The command line's one logging set-up: library modules log, the CLI decides what is shown.

By default WARNING and above reach stderr as the bare message (`record.getMessage()`, a
traceback appended when one is attached), the line format the commands have always printed;
`-v` adds INFO from cropduster and the emulator (the vehicles' STATUSTEXTs, link events), `-vv`
DEBUG. Other libraries stay at WARNING whatever the verbosity.
"""

from __future__ import annotations

import logging
import sys
from collections.abc import Callable

__all__ = ["OURS", "StderrHandler", "configure_logging", "before_each_line"]

OURS = ("cropduster", "cropduster_sim")  # the loggers -v opens up
_BEFORE: list[Callable[[], None]] = []  # called before a log line is written (see below)


def before_each_line(hook: Callable[[], None]) -> Callable[[], None]:
    """Call `hook` before each log line reaches stderr (a progress line on the terminal ends
    itself first, so the log line starts on its own); returns the function that removes it."""
    _BEFORE.append(hook)

    def remove() -> None:
        if hook in _BEFORE:
            _BEFORE.remove(hook)

    return remove


class StderrHandler(logging.StreamHandler):
    """A StreamHandler on whatever `sys.stderr` is when a record is emitted (not when the
    handler was made), so a redirected or captured stderr receives the lines."""

    def __init__(self) -> None:
        super().__init__(sys.stderr)
        self.setFormatter(logging.Formatter("%(message)s"))

    def emit(self, record: logging.LogRecord) -> None:
        """Write the record to the current sys.stderr."""
        for hook in list(_BEFORE):
            hook()
        self.stream = sys.stderr  # not setStream: that flushes the old one, which may be closed
        super().emit(record)


def configure_logging(verbosity: int = 0) -> StderrHandler:
    """Install the one stderr handler on the root logger (once per process: a second call
    only changes the levels) and set the levels for `verbosity` (0, 1 = -v, 2+ = -vv)."""
    root = logging.getLogger()
    handler = next((h for h in root.handlers if isinstance(h, StderrHandler)), None)
    if handler is None:
        handler = StderrHandler()
        root.addHandler(handler)
    root.setLevel(logging.WARNING)
    ours = logging.NOTSET if verbosity <= 0 else logging.INFO if verbosity == 1 else logging.DEBUG
    for name in OURS:
        logging.getLogger(name).setLevel(ours)
    return handler
