"""`cropduster view RUN_DIR --web HOST:PORT`: a finished run directory played back in a browser.

The page (cropduster.web) runs its own clock with a time slider, play/pause and a speed (default
``--speed``), and reads the states from this server; it sends nothing else (and, with
``--web-tiles URL``, its browser fetches the basemap's tiles from that server). The mission (for
the field) is RUN_DIR/mission.toml when the run left one, else ``--mission``, else the
missions/ folder's file named by summary.json. Serves until interrupted (Ctrl-C).
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import json
import signal
from pathlib import Path
from typing import TYPE_CHECKING

from cropduster.errors import ConfigError

if TYPE_CHECKING:
    from cropduster.web.server import LiveMap

__all__ = ["configure", "run", "find_mission", "MISSIONS"]

EXIT_OK = 0
MISSIONS = Path(__file__).resolve().parents[2] / "missions"


def configure(p: argparse.ArgumentParser) -> None:
    """RUN_DIR, --web, --web-token, --web-tiles, --speed and --mission."""
    from cropduster.cli.fly import positive
    from cropduster.cli.live import add_tiles_argument

    p.add_argument("run_dir", type=Path, metavar="RUN_DIR", help="a run directory (fly, demo, replay)")
    p.add_argument(
        "--web",
        default="127.0.0.1:8765",
        metavar="HOST:PORT",
        help="address to serve the page on (default 127.0.0.1:8765)",
    )
    p.add_argument(
        "--web-token", default=None, metavar="TOKEN", help="require ?token=TOKEN in the page's URL"
    )
    add_tiles_argument(p)
    p.add_argument(
        "--speed",
        type=positive("--speed"),
        default=10.0,
        metavar="S",
        help="playback speed, mission seconds per wall second (default 10)",
    )
    p.add_argument(
        "--mission",
        type=Path,
        default=None,
        metavar="FILE",
        help="the run's mission file (default: found from the run directory)",
    )


def find_mission(run_dir: Path, given: Path | None) -> Path:
    """The mission file to draw the run's field from (see the module doc)."""
    if given is not None:
        return given
    if (run_dir / "mission.toml").exists():
        return run_dir / "mission.toml"
    summ = run_dir / "summary.json"
    name = json.loads(summ.read_text()).get("mission") if summ.exists() else None
    if name and (MISSIONS / f"{name}.toml").exists():
        return MISSIONS / f"{name}.toml"
    raise ConfigError("--mission", None, f"{run_dir} names no mission file that can be found: give one")


async def serve(livemap: LiveMap, stop: asyncio.Event | None = None) -> None:
    """Serve ``livemap`` until SIGINT/SIGTERM (or ``stop`` is set)."""
    stop = stop or asyncio.Event()
    loop = asyncio.get_running_loop()
    for sig in (signal.SIGINT, signal.SIGTERM):
        with contextlib.suppress(NotImplementedError, RuntimeError):
            loop.add_signal_handler(sig, stop.set)
    url = await livemap.start()
    print(f"cropduster view: {url}", flush=True)
    try:
        await stop.wait()
    finally:
        await livemap.stop()


def run(args: argparse.Namespace) -> int:
    """Serve the run directory's playback until interrupted; exit 0."""
    from cropduster.cli.live import field_with_tiles
    from cropduster.config import load_mission
    from cropduster.web.playback import RunPlayback
    from cropduster.web.server import LiveMap, parse_web_address

    try:
        host, port = parse_web_address(args.web)
    except ValueError as exc:
        raise ConfigError("--web", args.web, str(exc).split(": ", 1)[-1]) from None
    if not (args.run_dir / "decisions.jsonl").exists():
        raise ConfigError("RUN_DIR", str(args.run_dir), "no decisions.jsonl: not a run directory")
    mission = load_mission(find_mission(args.run_dir, args.mission))
    pb = RunPlayback(args.run_dir, mission, speed=args.speed)
    pb.field = field_with_tiles(mission, args.web_tiles)
    livemap = LiveMap(pb.field, host, port, token=args.web_token, source=pb)
    asyncio.run(serve(livemap))
    return EXIT_OK
