"""The command line: one module per command (`simulate`, `plan`, `fly`, `demo`, `replay`, ...) and
`main`, the command table behind the `cropduster` console script. The only layer that starts the
emulator (`cropduster_sim`)."""

from cropduster.cli.main import main

__all__ = ["main"]
