"""The run directory fills up mid-flight: the planner stops cleanly. Its process gets a file
size limit (RLIMIT_FSIZE: every write past it fails with EFBIG, as a full disk fails with
ENOSPC), so its readings.csv, decisions.jsonl or a .tlog stops taking writes a few seconds into
the spraying. Then every pump is off and every drone RTLs, and `fly` exits 1 with one line, no
traceback. Judged from the emulator's own logs. ~10 s wall.
"""

from __future__ import annotations

import csv
import os
import resource
import subprocess

import numpy as np

from tests.service_helpers import fly_command, free_udp_port, start_world, write_mission

LIMIT_B = 150_000  # per file: readings.csv alone passes it about 40 mission s into the run


def _limited() -> None:
    """In the planner's process: no file may grow past LIMIT_B (CPython ignores SIGXFSZ)."""
    resource.setrlimit(resource.RLIMIT_FSIZE, (LIMIT_B, LIMIT_B))


def test_a_full_run_directory_mid_flight_stops_the_team_and_exits_1_in_one_line(tmp_path):
    mp = write_mission(tmp_path, t_end=300.0)
    # the drones take off where their footprints and the gate's lead (5.8 m here) are on the
    # field, so each sprays within the seconds the run directory has room for
    homes = "initial_m = [[15.0, 20.0], [35.0, 20.0], [55.0, 20.0], [75.0, 20.0]]"
    mp.write_text(
        mp.read_text().replace("initial_m = [[15.0, 8.0], [35.0, 8.0], [55.0, 8.0], [75.0, 8.0]]", homes)
    )
    assert homes in mp.read_text()
    port = free_udp_port()
    emu = tmp_path / "emu"
    th = start_world(mp, emu, port)
    out = tmp_path / "run"
    try:
        r = subprocess.run(
            fly_command(mp, th, out, port),
            capture_output=True,
            text=True,
            timeout=240,
            env=dict(os.environ, PYTHONUNBUFFERED="1"),
            preexec_fn=_limited,
        )
    finally:
        th.stop()
    assert r.returncode == 1, (r.returncode, r.stderr[-2000:])
    assert "Traceback" not in r.stderr, r.stderr[-3000:]
    errors = [ln for ln in r.stderr.splitlines() if "error" in ln]
    assert len(errors) == 1 and "cannot write the run directory" in errors[0], r.stderr[-2000:]
    assert "File too large" in errors[0], errors[0]
    with open(emu / "events.csv", newline="") as fh:
        events = list(csv.DictReader(fh))
    with open(emu / "sprays.csv", newline="") as fh:
        sprays = list(csv.DictReader(fh))
    assert {r["sysid"] for r in sprays} == {"1", "2", "3", "4"}  # they sprayed before the stop
    # a row of the world's spray log lays the litres its tanks gave over the step it ends
    step_s = min(np.diff(sorted({float(r["t_s"]) for r in sprays})))
    for sysid in ("1", "2", "3", "4"):
        rtl = [float(e["t_s"]) for e in events if e["sysid"] == sysid and "->RTL" in e["text"]]
        assert rtl, (sysid, [e["text"] for e in events if e["sysid"] == sysid][-8:])
        armed = [float(e["t_s"]) for e in events if e["sysid"] == sysid and e["text"] == "armed"]
        assert armed, sysid
        # stopped early: the mission runs 300 s from the takeoff (the emulator's clock starts first)
        assert rtl[0] - armed[0] < 200.0, (armed, rtl)
        # and nothing of what it laid was given at or after the RTL: the pump was off before it
        late = [s for s in sprays if s["sysid"] == sysid and float(s["t_s"]) - step_s >= rtl[0]]
        assert not late, (rtl[0], step_s, late[:3])
