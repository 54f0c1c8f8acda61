"""`cropduster demo --px4-sitl DIR [--drones N]`: the demo mission on real PX4 SITL (the SIH
quadrotor, cropduster.cli.px4sitl), the truth hosted by `cropduster world` observing each
instance's GCS link; the ending is the demo's own (cropduster.cli.demo.finish), with
"autopilot: PX4 SITL <version>" in summary.json and on the screen.

The planner flies PX4 through MAVSDK in OFFBOARD (docs/autopilot-notes.md#px4) without the
pump guard (PX4 runs no Lua). The world runs on the first drone's boot clock; the offset is
the one the reading validator measured. cropduster.cli.demo calls it with what it shares.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from cropduster.errors import ConfigError, CropdusterError

__all__ = ["PX4_SPEEDUP", "run_px4_sitl"]

PX4_SPEEDUP = 3.0  # MAVSDK's 20 Hz wall setpoints stay above PX4's 2 Hz OFFBOARD floor up to ~8
PX4_EKF_TIMEOUT_S = 300.0  # mission seconds for PX4's estimator to be healthy (~3 s measured)


def run_px4_sitl(
    args: argparse.Namespace, overrides: tuple[str, ...], port: int, finish: Callable[..., int]
) -> int:
    """PX4 team and world up, the mission flown, everything stopped, the screen printed:
    ``overrides`` of the demo mission, the sensors' UDP ``port``, the demo's ``finish``."""
    from cropduster.choices import Autopilot
    from cropduster.cli.args import out_dir_problem
    from cropduster.cli.progress import ProgressLine, progress_starter
    from cropduster.cli.px4sitl import Px4Team
    from cropduster.cli.running import fly_with
    from cropduster.cli.sitl import start_world, stop_world
    from cropduster.config import load_mission
    from cropduster.sensors.ingest import SensorSpec
    from cropduster.service.options import ServiceConfig

    speedup = float(args.speedup or PX4_SPEEDUP)
    mission = load_mission(args.mission, overrides=overrides)
    out: Path = args.out
    if why := out_dir_problem(out):  # the default ./demo-run, which argparse does not check
        raise ConfigError("--out", str(out), why)
    out.mkdir(parents=True, exist_ok=True)
    team = Px4Team(args.px4_sitl, mission, out / "px4", speedup)
    t0 = time.monotonic()
    cfg = ServiceConfig(
        mission=mission,
        vehicles=tuple(team.primary()),
        out=out,
        sensors=SensorSpec("udp", "127.0.0.1", port),
        speedup=speedup,
        autopilot=Autopilot.PX4,
        ekf_timeout_s=PX4_EKF_TIMEOUT_S,
        guard=False,
    )
    team.start()
    world = None
    try:
        world = start_world(args.mission, overrides, team.observer(), port, speedup, out / "world")
        print(
            f"cropduster demo: {team.count} PX4 SITL instances ({args.px4_sitl}), flying "
            f"{mission.name} ({float(mission.run.t_end_s):g} s at speedup {speedup:g}) -> {out}",
            flush=True,
        )
        svc = asyncio.run(fly_with(cfg, [progress_starter(ProgressLine())]))
    finally:
        try:
            if world is not None:
                stop_world(world, out / "world")
        finally:
            failed = team.failed()
            team.stop()
    if failed:
        raise CropdusterError(failed)
    ws = json.loads((out / "world" / "summary.json").read_text())
    versions = sorted({str(v.get("version")) for v in ws["vehicles"]})
    extra: dict[str, Any] = {
        "autopilot": f"PX4 SITL {', '.join(versions)}",
        "world_gaps": ws["gaps"],
        "px4_sitl": str(args.px4_sitl),
    }
    return finish(svc, out / "world", t0, extra)
