"""The world's --speedup verdict (WorldService._check_clocks) on a vehicle's time_boot_ms: a
router's delayed first frames do not make a vehicle at the given speedup look wrong, a vehicle
at another speedup is still refused."""

from __future__ import annotations

import numpy as np
import pytest

from cropduster.config import load_mission
from cropduster.errors import CropdusterError
from cropduster.observer.service import VERDICT_WALL_S, WorldConfig, WorldService
from cropduster.service.clocks import ClockCheck

SPEEDUP = 5.0


def _judge(tmp_path, frames: list[tuple[float, float]]) -> list[float]:
    """Feed (arrival wall s, vehicle boot s) frames in arrival order, judging every 0.1 s of
    wall time as the world's loop does; the wall times at which the verdict refused."""
    mission = load_mission(
        "missions/demo-field.toml", overrides=("vehicles.count=1", "vehicles.initial_m=[[20.0, 10.0]]")
    )
    svc = WorldService(WorldConfig(mission, ("tcp:127.0.0.1:9",), None, tmp_path, speedup=SPEEDUP))
    v = svc.vehicles[0]
    v.clock = ClockCheck(SPEEDUP)
    v.first_wall = frames[0][0]
    refused, k = [], 0
    for now in np.arange(frames[0][0], frames[-1][0], 0.1):
        while k < len(frames) and frames[k][0] <= now:
            v.clock.sample(*frames[k])
            k += 1
        try:
            svc._check_clocks(float(now))
        except CropdusterError as exc:
            assert f"--speedup = {SPEEDUP:g}" in str(exc)
            refused.append(float(now))
    return refused


def _router(w: float) -> float:
    """When a frame sent at wall time w arrives through a router that held the first 1.5 s
    back by 2 s, dropped what came next and forwarded the rest at once."""
    return w + 2.0 if w <= 1.5 else max(w, 3.5)


def test_a_router_delaying_the_first_frames_is_not_a_wrong_speedup(tmp_path):
    sent = np.arange(0.0, 20.0, 0.1)
    frames = sorted((_router(w), SPEEDUP * w) for w in sent if not 1.5 < w < 3.5)
    first = ClockCheck(SPEEDUP)  # what a single verdict at VERDICT_WALL_S would have said
    for a, b in frames:
        if a <= frames[0][0] + VERDICT_WALL_S:
            first.sample(a, b)
    r = first.mismatch()
    assert r is not None and r > 1.5 * SPEEDUP  # the delay alone made it look over 1.5 x fast
    assert _judge(tmp_path, frames) == []


def test_a_vehicle_at_another_speedup_is_refused_after_two_verdicts(tmp_path):
    frames = [(w, 4.0 * SPEEDUP * w) for w in np.arange(0.0, 20.0, 0.1)]
    refused = _judge(tmp_path, frames)
    assert refused and refused[0] == pytest.approx(2 * VERDICT_WALL_S, abs=0.15)
