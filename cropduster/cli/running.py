"""The planner service run by a command with tasks of its own beside it (a readings file played
on the mission clock, the demo's progress line): each starts when the service is ready and is
cancelled and awaited when the flight ends, so none outlives the run."""

from __future__ import annotations

import asyncio
import contextlib
from collections.abc import Callable, Coroutine, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

from cropduster.errors import ConfigError
from cropduster.sensors.ingest import Item, read_csv_readings

if TYPE_CHECKING:
    from cropduster.service.lifecycle import Service
    from cropduster.service.options import ServiceConfig

__all__ = ["Starter", "fly_with", "load_feed", "play_feed"]

Starter = Callable[["Service"], Coroutine[Any, Any, None]]  # a task's coroutine, given the service


async def fly_with(
    cfg: ServiceConfig,
    starters: Sequence[Starter] = (),
    ready: Callable[[Service], None] | None = None,
    connecting: Callable[[], None] | None = None,
) -> Service:
    """`fly(cfg)`, with one task per starter from the moment the service is ready (the mission
    clock runs, the drones take off); `ready` is called then too."""
    from cropduster.service.lifecycle import fly  # the service loads when a command flies

    tasks: list[asyncio.Task[None]] = []

    def started(svc: Service) -> None:
        loop = asyncio.get_running_loop()
        tasks.extend(loop.create_task(start(svc)) for start in starters)
        if ready is not None:
            ready(svc)

    try:
        return await fly(cfg, ready=started, connecting=connecting)
    finally:
        for task in tasks:
            task.cancel()
        for task in tasks:
            with contextlib.suppress(asyncio.CancelledError):
                await task


def load_feed(option: str, path: Path) -> list[tuple[float, Item]]:
    """Every row of a readings file (the service's readings.csv or a plain CSV with columns
    sensor,t,x_m,y_m,value) as (mission time it is received, item), in time order; a missing
    or malformed file is a ConfigError naming `option`, before anything connects."""
    try:
        rows = list(read_csv_readings(path))
    except OSError as exc:
        raise ConfigError(option, f"file:{path}", f"cannot read: {exc.strerror or exc}") from None
    return sorted(rows, key=lambda row: row[0])


def play_feed(rows: Sequence[tuple[float, Item]]) -> Starter:
    """A starter that puts each row into the service's reading queue when the mission clock
    reaches its receive time: a recorded feed played live, as if from the gateway."""

    async def play(svc: Service) -> None:
        for t_s, item in rows:
            await svc.clock.sleep_until(t_s)
            svc.queue.put(item)

    return play
