"""Nothing changes while all is well: the demo flown with the on-board pump guard ends with the same
pest and the same litres as without it (within 2 %), and the guard never forced a pump off.

Both runs are `cropduster demo` processes, shortened (2 drones, 120 s, summary only). The world
starts at the planner's mission time 0 in both (sim/world.py's start signal), so the guard's
preparation before the mission clock cannot give either world a head start. The pest is the
world's truth at the end (summary.json), the litres the application record's, measured from the
vehicles' own SERVO_OUTPUT_RAW in their tlogs; the forced pump-offs are counted twice, by the
planner (its warnings) and by the emulated vehicles (their "script forced output" events).
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
from pymavlink import mavutil

from cropduster.cli.main import main

TOLERANCE = 0.02
T_END_S = 120.0
LAG_OK_S = 1.0  # the demo mission's vehicles.link_timeout_s: the planner kept its clock
# 5x, not the demo's 10x: the comparison holds for two runs that kept their clock, and at 10x a
# loaded 2-core machine left one of the pair 4-17 s behind (lag p99) in three clean-clone runs
SHORT = (
    "--speedup",
    "5",
    "--drones",
    "2",
    "--set",
    f"run.t_end_s={T_END_S:g}",
    "--set",
    'run.outputs=["summary.json"]',
)
FORCED_WARNING = "pump guard forces the pump off while spraying"
NO_GUARD_WARNING = "flying without the on-board pump guard"


def _demo(out: Path, guard: bool) -> dict:
    """One shortened demo run: its summary, record, stderr, emulator events and CDG_OK count."""
    cmd = [sys.executable, "-m", "cropduster", "demo", "--out", str(out), *SHORT]
    if not guard:
        cmd.append("--no-guard")
    r = subprocess.run(
        cmd, capture_output=True, text=True, timeout=240, env=dict(os.environ, PYTHONUNBUFFERED="1")
    )
    assert r.returncode == 0, r.stderr[-2000:]
    tlog = mavutil.mavlink_connection(str(out / "vehicle-1.tlog"))
    alive = 0  # the guard's once-a-second report, as the planner received it
    while (msg := tlog.recv_match(type="NAMED_VALUE_FLOAT")) is not None:
        alive += msg.name == "CDG_OK"
    tlog.close()
    return {
        "summary": json.loads((out / "summary.json").read_text()),
        "record": json.loads((out / "record.json").read_text()),
        "stderr": r.stderr,
        "events": (out / "emulator" / "events.csv").read_text(),
        "cdg_ok": alive,
    }


@pytest.mark.slow
def test_the_demo_with_the_guard_equals_the_demo_without_it(tmp_path: Path) -> None:
    guarded = _demo(tmp_path / "guard", guard=True)
    bare = _demo(tmp_path / "no-guard", guard=False)
    for run in (guarded, bare):
        s = run["summary"]
        assert s["t"][-1] == pytest.approx(T_END_S, abs=1.0)
        assert s["truth_offset_s"] == 0.0  # the demo's world starts at the mission's time 0 ...
        # ... as the readings say by themselves: each is stamped with the truth's time, which
        # runs on its 0.2 s steps at most a step and a loop's delay behind its arrival
        assert -1.0 <= s["sensor_offset_s"] <= 0.05, s["sensor_offset_s"]
    # the guard ran in the one and not in the other: the vehicle's reports (about one a vehicle
    # second through the flight), the planner's warning per vehicle
    assert guarded["cdg_ok"] >= 0.5 * T_END_S and bare["cdg_ok"] == 0
    assert NO_GUARD_WARNING not in guarded["stderr"] and bare["stderr"].count(NO_GUARD_WARNING) == 2
    # a planner that fell behind its clock (an overloaded machine) flies each run differently,
    # and one stalled for CDG_TIMEOUT (0.5 s of wall) is, to the guard, a planner gone
    lags = [run["summary"]["lag_s"] for run in (guarded, bare)]
    load = f"command lag {lags} s (healthy below {LAG_OK_S:g} s)"
    # it never forced a pump off
    assert FORCED_WARNING not in guarded["stderr"], load
    forced = [e for e in guarded["events"].splitlines() if "script forced output" in e]
    assert forced == [], (forced, load)
    # the same pest at the end, the same litres sprayed
    pest = [float(run["summary"]["amount_truth"][-1]) for run in (guarded, bare)]
    litres = [float(run["record"]["total_l"]) for run in (guarded, bare)]
    assert litres[1] > 5.0  # the drones sprayed: the comparison means something
    assert abs(pest[0] - pest[1]) <= TOLERANCE * pest[1], (pest, load)
    assert abs(litres[0] - litres[1]) <= TOLERANCE * litres[1], (litres, load)


def test_a_bad_set_is_one_line_and_exit_2_before_the_emulator_starts(tmp_path: Path, capsys) -> None:
    out = tmp_path / "d"
    assert main(["demo", "--out", str(out), "--set", "model.alpha=1.5"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "model.alpha = 1.5" in err, err
    assert not (out / "emulator").exists()
