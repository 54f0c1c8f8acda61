"""An unusable --out, in every command that writes one: an existing file, a path under /proc, a
folder nothing may be written in (sysfs: refused even to root, as a read-only mount is) and
/dev/full. Each is one line naming --out and exit 2, before the command loads, runs or
connects anything (the vehicle given to fly and demo's emulator are never reached)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
DEMO = str(ROOT / "missions" / "demo-field.toml")


def _commands(tmp: Path) -> dict[str, list[str]]:
    """Each command with everything it needs but --out."""
    readings = tmp / "readings.csv"
    readings.write_text("sensor,t,x_m,y_m,value\n")
    return {
        "simulate": ["simulate", DEMO],
        "sweep": ["sweep", DEMO, "--param", "vehicles.kp=1,2"],
        "plan": ["plan", DEMO],
        "fly": ["fly", DEMO, *["--vehicle", "tcp:127.0.0.1:9"] * 4],
        "replay": ["replay", str(readings), "--mission", DEMO],
        "demo": ["demo"],
        "record": ["record", str(tmp), "--mission", DEMO],
    }


OUTS = {
    "/proc": "/proc/cropduster-out",
    "unwritable folder": "/sys/kernel",
    "/dev/full": "/dev/full",
}


@pytest.mark.parametrize("kind", ["existing file", *OUTS])
@pytest.mark.parametrize("command", ["simulate", "sweep", "plan", "fly", "replay", "demo", "record"])
def test_an_unusable_out_is_one_line_and_exit_2(tmp_path, monkeypatch, capsys, command, kind):
    from cropduster.cli.main import main

    existing = tmp_path / "a-file"
    existing.write_text("keep me\n")
    out = str(existing) if kind == "existing file" else OUTS[kind]
    monkeypatch.chdir(tmp_path)
    assert main([*_commands(tmp_path)[command], "--out", out]) == 2
    cap = capsys.readouterr()
    lines = cap.err.strip().splitlines()
    assert len(lines) == 1 and f"--out = {out!r}" in lines[0], cap.err[-2000:]
    assert "Traceback" not in cap.err and cap.out == "", cap.out[-500:]
    assert existing.read_text() == "keep me\n"


def test_the_process_exits_2_for_simulate_into_dev_full(tmp_path):
    r = subprocess.run(
        [sys.executable, "-m", "cropduster", "simulate", DEMO, "--out", "/dev/full"],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert r.returncode == 2 and r.stderr.count("\n") == 1, r.stderr[-2000:]
    assert "--out = '/dev/full': exists and is not a folder" in r.stderr
