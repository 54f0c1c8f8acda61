"""A terminal's Ctrl-C during `cropduster demo`: SIGINT to the demo's whole process group, as a
terminal sends it to its foreground job. The emulator runs in its own process group, so the
planner alone is interrupted: it turns every pump off and RTLs the team through the live emulator,
then ends it; exit 0 and no unanswered command. ~20 s wall.
"""

from __future__ import annotations

import csv
import json
import os
import signal
import subprocess
import sys
import time


def _line_with(proc: subprocess.Popen, needle: str, timeout_s: float) -> str:
    """The demo's first stdout line (or progress update) containing `needle`."""
    end = time.monotonic() + timeout_s
    buf = ""
    assert proc.stdout is not None
    while time.monotonic() < end:
        ch = proc.stdout.read(1)
        if not ch:
            raise AssertionError(f"demo exited {proc.wait()}: {buf[-2000:]}")
        buf += ch
        if ch in "\r\n" and buf.strip() and needle in buf.splitlines()[-1]:
            return buf
    raise AssertionError(f"no {needle!r} in {timeout_s} s: {buf[-2000:]}")


def test_ctrl_c_in_the_terminal_stops_the_demo_cleanly_with_exit_0(tmp_path):
    out = tmp_path / "demo-run"
    proc = subprocess.Popen(
        [sys.executable, "-m", "cropduster", "demo", "--out", str(out)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=dict(os.environ, PYTHONUNBUFFERED="1"),
        start_new_session=True,  # the demo's own process group: the terminal's foreground job
    )
    try:
        seen = _line_with(proc, "4/4 drones airborne", 120)
        time.sleep(1.0)
        os.killpg(proc.pid, signal.SIGINT)  # what the terminal does on Ctrl-C
        rest, err = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
    text = seen + rest + err
    assert proc.returncode == 0, (proc.returncode, err[-3000:])
    assert "no COMMAND_ACK" not in text, text[-3000:]
    s = json.loads((out / "summary.json").read_text())
    assert s["stopped_by"] == "stop" and s["pump_off_refused_at_stop"] == [], s["stopped_by"]
    # the emulator lived to obey the stop: every drone's pump off, then RTL, in its own log
    with open(out / "emulator" / "events.csv", newline="") as fh:
        events = list(csv.DictReader(fh))
    with open(out / "emulator" / "sprays.csv", newline="") as fh:
        sprays = list(csv.DictReader(fh))
    for sysid in ("1", "2", "3", "4"):
        rtl = [float(e["t_s"]) for e in events if e["sysid"] == sysid and "->RTL" in e["text"]]
        assert rtl, (sysid, [e["text"] for e in events if e["sysid"] == sysid][-10:])
        late = [r for r in sprays if r["sysid"] == sysid and float(r["t_s"]) >= rtl[0]]
        assert not late, (sysid, rtl[0], late[:3])  # its pump was off before it turned home
