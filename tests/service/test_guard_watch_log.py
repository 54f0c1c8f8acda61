"""The planner's log of the on-board guard's overrides: every CDG_OK report that forces the pump
off while the planner sprays is counted, and one warning is logged per episode (each change of
the conditions), not one per report at the guard's 10 Hz."""

from __future__ import annotations

import logging
from types import SimpleNamespace

from cropduster.onboard.config import CONDITION_BITS
from cropduster.service.guard import GuardWatch

WARNING = "the pump guard forces the pump off while spraying"


def watch() -> GuardWatch:
    cfg = SimpleNamespace(system_id=255, component_id=190, spray_method="relay")
    link = SimpleNamespace(
        frame_listeners=[], cfg=cfg, target_system=1, state=SimpleNamespace(spray_rate=2.0), flying=True
    )
    return GuardWatch(link, "vehicle 1")  # type: ignore[arg-type]


def report(w: GuardWatch, *names: str) -> None:
    bits = sum(CONDITION_BITS[n] for n in names)
    w.monitor.on_named_float("CDG_OK", float(bits))
    w._report(bits)


def test_one_warning_per_episode_and_every_report_counted(caplog) -> None:
    w = watch()
    caplog.set_level(logging.WARNING, logger="cropduster.service.guard")
    for _ in range(30):  # a planner stall: 3 s of the guard's reports, heartbeat lost
        report(w, "heartbeat")
    for _ in range(20):  # then the autopilot's failsafe changes the mode too
        report(w, "heartbeat", "mode")
    report(w)  # released
    for _ in range(5):  # a new episode with the same condition as the first
        report(w, "heartbeat")
    told = [r.getMessage() for r in caplog.records if WARNING in r.getMessage()]
    assert told == [
        f"vehicle 1: {WARNING}: heartbeat",
        f"vehicle 1: {WARNING}: heartbeat,mode",
        f"vehicle 1: {WARNING}: heartbeat",
    ]
    assert w.forced == 55 and w.forced_conditions == {"heartbeat", "mode"}
