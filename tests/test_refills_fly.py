"""Refills in `cropduster fly` against the emulator over real sockets (cropduster.refills): the
tender away from every home, the demo's tapering law, a threshold. The truth is the emulator's
own record (tracks.csv, events.csv): where each tank was refilled, the tank level whenever the
pump ran, and the pump between the threshold and the next take-off."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import pytest

from tests.service_helpers import decisions, emulator_events, free_udp_port, run_planner, start_world, tracks
from tests.service_helpers import write_mission as write_service_mission

STATION = (60.0, 30.0)  # inside the field, off every home, clear of the no-spray zone
BELOW = 0.15
# the planner charges each tank per tick, so a planner ticking late under load would undercount
# what the pump sprayed meanwhile: 10x keeps the ticks on time on a loaded 2-core machine
SPEEDUP = 10.0


def write_mission(tmp_path: Path) -> Path:
    """The service tests' mission, a small tank, the paper's law, one tender at STATION."""
    p = write_service_mission(tmp_path, t_end=160.0, payload=1.0, refill_s=10.0, law="original", k=0.5)
    text = p.read_text().replace("fence_margin_m = 3.0\n", f"fence_margin_m = 3.0\nrefill_below = {BELOW}\n")
    p.write_text(text + f"[refill]\nstation_m = [{STATION[0]}, {STATION[1]}]\nstations = 1\n")
    return p


@pytest.mark.slow
def test_fly_refills_at_the_tender_with_the_pump_off_from_the_threshold_to_the_take_off(
    tmp_path: Path,
) -> None:
    mp = write_mission(tmp_path)
    port = free_udp_port()
    emu, out = tmp_path / "emu", tmp_path / "run"
    th = start_world(mp, emu, port, speedup=SPEEDUP)
    try:
        conns = [x for _, p in th.addresses for x in ("--vehicle", f"tcp:127.0.0.1:{p}")]
        cmd = [sys.executable, "-m", "cropduster", "fly", str(mp), "--sensors", f"udp:127.0.0.1:{port}"]
        r = run_planner([*cmd, "--out", str(out), "--speedup", str(SPEEDUP), *conns])
    finally:
        th.stop()
    assert r.returncode == 0, r.stderr[-2000:]
    assert "cropduster fly: refills: drone 0:" in r.stdout and "s per refill" in r.stdout, r.stdout[-2000:]
    from cropduster.config import load_mission

    starts = np.asarray(load_mission(mp).vehicles.initial_m, dtype=float)
    rows = tracks(emu)
    ev = emulator_events(emu)
    refilled = [e for e in ev if "tank refilled" in e["text"]]
    by_sysid = {s: sum(e["sysid"] == s for e in refilled) for s in {r["sysid"] for r in rows}}
    assert sum(by_sysid.values()) >= 2, ev[-20:]

    def xy(row: dict) -> np.ndarray:
        return starts[int(row["sysid"]) - 1] + [float(row["east_m"]), float(row["north_m"])]

    for e in refilled:  # every refill at the tender, landed and disarmed, not at home
        mine = [r for r in rows if r["sysid"] == e["sysid"]]
        at = min(mine, key=lambda r: abs(float(r["t_s"]) - float(e["t_s"])))
        assert np.hypot(*(xy(at) - STATION)) < 3.0 and at["armed"] == "0", (e, at)
    # the pump never ran below the threshold (the emulator's own tank) by more than the planner
    # can spray between the tick whose count crossed it and the pump-off's arrival: one model
    # step and the flight's own largest tick lag, at the highest flow the tracks show
    m = load_mission(mp)
    lag_max = float(json.loads((out / "summary.json").read_text())["lag_s"]["max"])
    reaction_s = float(m.model.dt) * float(m.field.time_scale_s) + lag_max
    for s in by_sysid:
        mine = [r for r in rows if r["sysid"] == s]
        full = max(float(r["tank_l"]) for r in mine)
        t, tank = (np.array([float(r[k]) for r in mine]) for k in ("t_s", "tank_l"))
        flow = float(np.max(-np.diff(tank) / np.maximum(np.diff(t), 1e-9), initial=0.0))
        floor = BELOW * full - flow * reaction_s
        low = [r for r in mine if float(r["spray_fraction"]) > 0 and float(r["tank_l"]) < floor]
        assert not low, (low[:3], floor, flow, reaction_s)
    # between leaving the coverage and climbing again the pump is off: from each LAND at the
    # station, back by the trip the planner measured, on to the first row above 3 m after it
    dec = decisions(out)
    for d in dec:
        for e in d.get("events", []):
            if e["kind"] == "land":
                assert e["reason"] == "at the refill station", e
    summary = json.loads((out / "summary.json").read_text())
    assert sum(summary["refills"]) >= 2 and len(summary["refill_queue_s"]) == 4, summary
    for i, k in enumerate(summary["refills"]):
        assert k <= by_sysid.get(str(i + 1), 0) <= k + 1, (i, summary["refills"], by_sysid)
    for i in range(4):
        mine_ev = [(d["t"], e) for d in dec for e in d.get("events", []) if e["vehicle"] == i]
        sent = [t for t, e in mine_ev if e["kind"] == "pump_off" and e["reason"] == "refill"]
        lands = [t for t, e in mine_ev if e["kind"] == "land"]
        emu_lands = [
            float(e["t_s"]) for e in ev if e["sysid"] == str(i + 1) and e["text"] == "mode GUIDED->LAND"
        ]
        assert len(emu_lands) == len(lands), (i, lands, emu_lands)
        mine = [r for r in rows if r["sysid"] == str(i + 1)]
        for t_land, t_emu in zip(lands, emu_lands, strict=True):
            trip = t_land - max(t for t in sent if t <= t_land)
            t_after = [
                float(r["t_s"]) for r in mine if float(r["t_s"]) > t_emu + 5 and float(r["alt_m"]) > 3.0
            ]
            t_up = min(t_after) if t_after else float("inf")
            on = [
                r
                for r in mine
                if t_emu - trip + 2.0 < float(r["t_s"]) < t_up and float(r["spray_fraction"]) > 0
            ]
            print(f"drone {i}: trip {trip:.1f} s, LAND at emulator t {t_emu:.1f} s, airborne {t_up:.1f} s")
            assert trip > 2.0 and not on, (i, trip, on[:3])
    rejoins = [e["reason"] for d in dec for e in d.get("events", []) if e["kind"] == "include"]
    assert "rejoins after refill 1" in rejoins, rejoins
