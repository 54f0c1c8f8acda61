"""`fly --refill-confirm` against the emulator over real sockets: a drone landed at the tender
waits there, disarmed and pump off, past the automatic refill time, until the crew's line on
the planner's stdin; then it takes off. The truth is the emulator's own track (tracks.csv) and
the planner's decisions.jsonl (cropduster.service.crew_confirm, docs/reference.md)."""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from tests.service_helpers import decisions, emulator_events, free_udp_port, start_world, tracks, wait_line
from tests.test_refills_fly import SPEEDUP, STATION, write_mission

REFILL_S = 10.0  # the mission's refill.refill_s (tests.test_refills_fly.write_mission)
HOLD_S = 30.0  # the crew confirms this long after the prompt (mission s), past the automatic 12 s


@pytest.mark.slow
def test_a_drone_waits_landed_at_the_tender_until_the_crew_confirms_then_takes_off(tmp_path: Path) -> None:
    mp = write_mission(tmp_path)
    port = free_udp_port()
    emu, out = tmp_path / "emu", tmp_path / "run"
    th = start_world(mp, emu, port, speedup=SPEEDUP)
    conns = [x for _, p in th.addresses for x in ("--vehicle", f"tcp:127.0.0.1:{p}")]
    cmd = [sys.executable, "-m", "cropduster", "fly", str(mp), "--sensors", f"udp:127.0.0.1:{port}"]
    cmd += ["--out", str(out), "--speedup", str(SPEEDUP), "--refill-confirm", *conns]
    try:
        env = dict(os.environ, PYTHONUNBUFFERED="1")
        pipe = subprocess.PIPE
        proc = subprocess.Popen(cmd, text=True, env=env, stdin=pipe, stdout=pipe, stderr=pipe)
        asked = wait_line(proc, "is at the refill station", timeout=180.0)
        m = re.search(r"drone (\d+) is at the refill station \(t = ([\d.]+) s\)", asked)
        assert m, asked
        sysid, t_asked = int(m.group(1)), float(m.group(2))
        _until_tick(out, t_asked + HOLD_S)  # the planner's own ticks (it may lag the clock)
        assert proc.stdin is not None
        proc.stdin.write(f"{sysid}\n")
        proc.stdin.flush()
        said = wait_line(proc, f"drone {sysid}: refill confirmed by the crew", timeout=30.0)
        t_confirm = float(re.search(r"at t = ([\d.]+) s", said).group(1))  # type: ignore[union-attr]
        rest, err = proc.communicate(timeout=300.0)
    finally:
        th.stop()
    assert proc.returncode == 0, err[-2000:]
    assert t_confirm - t_asked >= HOLD_S > REFILL_S + 2.0, (t_asked, t_confirm)
    i = sysid - 1
    mine = [(float(d["t"]), e) for d in decisions(out) for e in d.get("events", []) if e["vehicle"] == i]
    lands = [t for t, e in mine if e["kind"] == "land" and e["reason"] == "at the refill station"]
    offs = [t for t, e in mine if e["kind"] == "takeoff" and e["reason"] == "refilled"]
    t_land = max(t for t in lands if t <= t_asked)
    t_off = min(t for t in offs if t >= t_land)
    # it took off only on the confirmation, long after the automatic count would have had it full
    assert t_confirm - 0.5 <= t_off <= t_confirm + 5.0, (t_land, t_asked, t_confirm, t_off)
    assert t_off - t_asked > REFILL_S + 2.0 + 10.0
    # the emulator's own track: disarmed within 3 m of the tender, pump off, for the whole wait
    # (its clock is the emulator's: the wait is the drone's landed stretch of that landing)
    from cropduster.config import load_mission

    start = np.asarray(load_mission(mp).vehicles.initial_m, dtype=float)[i]
    rows = [r for r in tracks(emu) if r["sysid"] == str(sysid)]
    emu_lands = [
        float(e["t_s"])
        for e in emulator_events(emu)
        if e["sysid"] == str(sysid) and e["text"] == "mode GUIDED->LAND"
    ]
    assert len(emu_lands) == len(lands), (lands, emu_lands)
    t_emu = emu_lands[lands.index(t_land)]  # that LAND on the emulator's own clock
    after = [r for r in rows if float(r["t_s"]) > t_emu]
    k0 = next(k for k, r in enumerate(after) if r["armed"] == "0")  # touched down
    k1 = next((k for k in range(k0, len(after)) if after[k]["armed"] == "1"), len(after))
    wait = after[k0:k1]
    wait_s = float(wait[-1]["t_s"]) - float(wait[0]["t_s"])
    assert wait_s >= 0.8 * (t_confirm - t_asked), (wait_s, t_asked, t_confirm)
    for r in wait:
        xy = start + [float(r["east_m"]), float(r["north_m"])]
        assert np.hypot(*(xy - STATION)) < 3.0 and float(r["spray_fraction"]) == 0.0, r
    t_up = [
        float(r["t_s"]) for r in rows if float(r["t_s"]) > float(wait[-1]["t_s"]) and float(r["alt_m"]) > 3.0
    ]
    assert t_up, "never airborne again after the confirmation"
    assert "refill confirmed by the crew" in said and rest is not None


def _until_tick(out: Path, t_s: float, timeout_s: float = 180.0) -> None:
    """Wait until the planner's decisions.jsonl (flushed every tick) reaches mission time t_s."""
    end = time.monotonic() + timeout_s
    path = out / "decisions.jsonl"
    while time.monotonic() < end:
        lines = []
        if path.exists():
            with open(path, "rb") as fh:  # its last lines: a tick is a few kB
                fh.seek(max(fh.seek(0, 2) - 65536, 0))
                lines = fh.read().decode(errors="replace").splitlines()[1:]
        for line in reversed(lines):
            try:
                if float(json.loads(line)["t"]) >= t_s:
                    return
                break
            except (ValueError, KeyError):  # a line still being written
                continue
        time.sleep(0.2)
    raise AssertionError(f"the planner never reached t = {t_s} s")
