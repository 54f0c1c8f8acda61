"""`--web HOST:PORT` of `fly`, `demo` and `replay`: the live map served from the planner's own
loop while it flies (cropduster.web). The map only watches: it is fed from the service's tick
record and the readings' verdicts, and a slow or closed browser never slows the planner."""

from __future__ import annotations

import argparse
import asyncio
import math
from collections.abc import Callable
from typing import TYPE_CHECKING, Any

import numpy as np

from cropduster.errors import ConfigError

if TYPE_CHECKING:
    from cropduster.config import Mission
    from cropduster.refills import RefillCrew
    from cropduster.service.lifecycle import Service
    from cropduster.web.state import RefillView

__all__ = [
    "add_web_arguments",
    "add_tiles_argument",
    "field_with_tiles",
    "refill_view",
    "tile_template",
    "web_address",
    "web_starter",
]


def add_web_arguments(p: argparse.ArgumentParser) -> None:
    """--web, --web-token and --web-tiles (default off)."""
    p.add_argument(
        "--web",
        default=None,
        metavar="HOST:PORT",
        help="serve the live map in a browser on HOST:PORT (127.0.0.1 unless told otherwise; a bare "
        "PORT binds 127.0.0.1; read-only: the page sends no commands)",
    )
    p.add_argument("--web-token", default=None, metavar="TOKEN", help="require ?token=TOKEN in the URL")
    add_tiles_argument(p)


def add_tiles_argument(p: argparse.ArgumentParser) -> None:
    """--web-tiles URL: the optional basemap (cropduster.web.tiles); off by default."""
    p.add_argument(
        "--web-tiles",
        default=None,
        type=tile_template,
        metavar="URL",
        help="with --web: draw map tiles under the field from this template, "
        "http(s)://HOST/{z}/{x}/{y}.png, placed by field.origin (default: none, the page asks "
        "for no tile)",
    )


def tile_template(text: str) -> str:
    """An argparse type for --web-tiles: a tile URL template, refused in one line otherwise."""
    from cropduster.web.tiles import parse_tile_template

    try:
        return parse_tile_template(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(f"--web-tiles = {text!r}: {exc}") from None


def web_address(text: str | None) -> tuple[str, int] | None:
    """--web checked before anything connects (one line naming it when it is wrong)."""
    if text is None:
        return None
    from cropduster.web.server import parse_web_address

    try:
        return parse_web_address(text)
    except ValueError as exc:
        raise ConfigError("--web", text, str(exc)) from None


def web_starter(
    address: tuple[str, int],
    token: str | None,
    mission: Mission,
    announce: Callable[[str], None],
    truth: Callable[[float], np.ndarray] | None = None,
    *,
    tiles: str | None = None,
) -> Callable[[Service], Any]:
    """A fly_with starter: the live map up when the service is ready, fed every tick, down when
    the flight ends (the starter's task is cancelled then); ``truth`` gives the world's grid at
    a mission time where the run knows it; ``tiles`` a --web-tiles template (checked here,
    before anything connects)."""
    view = field_with_tiles(mission, tiles)

    async def start(svc: Service) -> None:
        from cropduster.web.feed import LiveFeed
        from cropduster.web.server import LiveMap

        livemap = LiveMap(view, address[0], address[1], token=token)
        announce(await livemap.start())
        feed = LiveFeed(livemap, mission)
        full = float(mission.vehicles.payload) or math.inf

        def on_tick(t_s: float, rec: dict[str, Any], obs: Any) -> None:
            feed.tick(
                t_s,
                rec,
                [d.link.state for d in svc.drones],
                tank_pct=[round(100.0 * d.payload / full, 1) for d in svc.drones],
                last_telemetry_s=np.asarray(obs.last_telemetry_s, dtype=float).tolist(),
                lag_s=svc.lags[-1] if svc.lags else None,
                density=svc.ctrl.density.density() if feed.heat_due() else None,
                truth=truth,
                refill=refill_view(svc.ctrl.crew, t_s, obs),
            )

        def on_readings(accepted: list[Any], rejected: list[tuple[object, str]]) -> None:
            rows = [(r.x_m, r.y_m, r.value, False, "") for r in accepted]
            for item, why in rejected:
                xy = _position(item)
                if xy is not None:
                    rows.append((*xy, _value(item), True, why))
            feed.readings(rows)

        svc.recorder.listeners.append(on_tick)
        svc.feed.listeners.append(on_readings)
        try:
            await asyncio.Event().wait()  # until the flight ends and cancels this task
        finally:
            svc.recorder.listeners.remove(on_tick)
            svc.feed.listeners.remove(on_readings)
            await livemap.stop()

    return start


def refill_view(crew: RefillCrew, t_s: float, obs: Any) -> RefillView:
    """The live map's view of the refill cycle at mission time t_s: phases, refills, the
    tenders, who holds a slot, and the queue in the order the crew will serve it."""
    from cropduster.web.state import QueueEntry, RefillView

    stations = sorted({(round(float(x), 2), round(float(y), 2)) for x, y in crew.station})
    return RefillView(
        phases=[p.value for p in crew.phase],
        refills=[int(k) for k in crew.refills],
        stations=[[x, y] for x, y in stations],
        serving=sorted(int(i) for i in crew.slots),
        queue=[QueueEntry(i, round(max(t_s - float(crew.queued_at[i]), 0.0), 1)) for i in crew.waiting(obs)],
    )


def field_with_tiles(mission: Mission, tiles: str | None) -> Any:
    """The page's FieldView of ``mission``, with the --web-tiles basemap when one is given (one
    line naming --web-tiles when the mission has no field.origin to place it by)."""
    from cropduster.web.state import field_view
    from cropduster.web.tiles import with_basemap

    try:
        return with_basemap(field_view(mission), mission, tiles)
    except ValueError as exc:
        raise ConfigError("--web-tiles", tiles, str(exc)) from None


def _position(item: object) -> tuple[float, float] | None:
    """A rejected item's position where it has a finite one (a Reading, or a validator's row)."""
    try:
        if isinstance(item, tuple):
            x, y = float(item[2]), float(item[3])
        else:
            x, y = float(getattr(item, "x_m")), float(getattr(item, "y_m"))  # noqa: B009
    except (AttributeError, IndexError, TypeError, ValueError):
        return None
    return (x, y) if math.isfinite(x) and math.isfinite(y) else None


def _value(item: object) -> float:
    try:
        v = float(item[4]) if isinstance(item, tuple) else float(getattr(item, "value"))  # noqa: B009
    except (AttributeError, IndexError, TypeError, ValueError):
        return math.nan
    return v
