"""The CLI in-process: simulate writes summary + figures; malformed missions exit 2 in one line."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from cropduster.simulation import closed_loop as simulate_module
from cropduster.cli.main import COMMANDS, main
from cropduster.plots import node_extent

ROOT = Path(__file__).resolve().parents[1]
EX1 = ROOT / "missions" / "paper-example-1.toml"
# a short, coarse Example I so the CLI test stays fast
FAST = ["--set", "model.nx=20", "--set", "model.ny=20", "--set", "model.dt=0.01",
        "--set", "run.t_end_s=1.0", "--set", "sensors.mesh=[9, 9]", "--set", "sensors.period_s=0.05"]


def test_simulate_writes_summary_and_figures(tmp_path: Path, capsys) -> None:
    out = tmp_path / "ex1"
    assert main(["simulate", str(EX1), "--out", str(out), *FAST]) == 0
    s = json.loads((out / "summary.json").read_text())
    assert s["peak"] == max(s["total"]) and s["final"] == s["total"][-1]
    assert s["t"][-1] == pytest.approx(1.0)
    assert len(s["vehicles"]) == 4 and set(s["vehicles"][0]) == {"x", "y", "gx", "gy"}
    assert len(s["sprayed"]) == len(s["killed"]) == len(s["sensors_read"]) == 4
    assert all(0 < k <= r <= s["payload"] for k, r in zip(s["killed"], s["sprayed"], strict=True))
    assert s["uncontrolled"]["final"] > s["final"]  # the baseline drawn in total.png
    for name in ("total.png", "snapshots.png", "field.gif"):
        assert (out / name).stat().st_size > 1000
    with Image.open(out / "field.gif") as im:
        assert im.n_frames > 10
    assert "final/peak" in capsys.readouterr().out


def test_no_control_and_set_override(tmp_path: Path) -> None:
    out = tmp_path / "off"
    argv = ["simulate", str(EX1), "--out", str(out), "--no-control", *FAST,
            "--set", 'run.outputs=["summary.json"]']
    assert main(argv) == 0
    s = json.loads((out / "summary.json").read_text())
    assert s["control"] is False and sum(s["sprayed"]) == 0.0 and sum(s["killed"]) == 0.0
    assert not (out / "total.png").exists()


@pytest.mark.parametrize(
    "override,key",
    [
        ("model.alpha=1.5", "model.alpha"),
        ("vehicles.kp=-1", "vehicles.kp"),
        ("control.law=nope", "control.law"),
        ("vehicles.bogus=1", "vehicles.bogus"),
        ("control.params.k='a'", "control.params.k = 'a'"),
        ("control.params.gain=1", "control.params.gain"),
        ("control.law=lawnmower --set control.params={ total = -1 }", "control.params.total = -1"),
        ("control.start_t=0.2", "cropduster: error: control.start_t was renamed control.start_s "
                                "(seconds)\n"),
    ],
)
def test_malformed_mission_is_one_line_exit_2(tmp_path: Path, capsys, override, key) -> None:
    sets = [a for o in override.split(" --set ") for a in ("--set", o)]
    code = main(["simulate", str(EX1), "--out", str(tmp_path / "x"), *FAST, *sets])
    err = capsys.readouterr().err
    assert code == 2
    assert err.count("\n") == 1 and err.startswith("cropduster: error: ")
    assert key in err and "Traceback" not in err
    assert not (tmp_path / "x").exists()  # refused before anything ran or was written


def test_a_bug_inside_a_run_is_exit_1_with_traceback(tmp_path: Path, capsys, monkeypatch) -> None:
    def broken(*args, **kw):
        raise ValueError("operands could not be broadcast together")  # a numpy-style bug

    monkeypatch.setattr(simulate_module.TruthWorld, "step", broken)
    code = main(["simulate", str(EX1), "--out", str(tmp_path / "x"), *FAST])
    err = capsys.readouterr().err
    assert code == 1
    assert "Traceback" in err and "broadcast" in err


def test_snapshot_pixels_are_centred_on_grid_nodes() -> None:
    """imshow puts pixel centres at extent edges + (k + 1/2) * pixel width: they must be the
    node coordinates x_i = xmin + i * (xmax - xmin) / nx of the field grid."""
    extent, shape = (10.0, 70.0, -5.0, 25.0), (16, 31)  # ny = 15, nx = 30
    x0, x1, y0, y1 = node_extent(extent, shape)
    px = x0 + (np.arange(shape[1]) + 0.5) * (x1 - x0) / shape[1]
    py = y0 + (np.arange(shape[0]) + 0.5) * (y1 - y0) / shape[0]
    np.testing.assert_allclose(px, np.linspace(10.0, 70.0, 31), atol=1e-12)
    np.testing.assert_allclose(py, np.linspace(-5.0, 25.0, 16), atol=1e-12)


def test_bad_toml_file_and_missing_file(tmp_path: Path, capsys) -> None:
    bad = tmp_path / "bad.toml"
    bad.write_text("[field\npolygon_m = 3\n")
    assert main(["simulate", str(bad), "--out", str(tmp_path / "o")]) == 2
    assert main(["simulate", str(tmp_path / "none.toml"), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 2 and all(e.startswith("cropduster: error: ") for e in err)


DEMO = str(ROOT / "missions" / "demo-field.toml")
FLY = ["fly", DEMO, "--vehicle", "tcp:127.0.0.1:9", "--out", "o"]
REPLAY = ["replay", "readings.csv", "--mission", DEMO, "--out", "o"]
SIM = ["simulate", str(EX1), "--out", "o"]


@pytest.mark.parametrize("argv,line", [
    ([*FLY, "--bogus"], "cropduster fly: error: unrecognized arguments: --bogus"),
    (["fly", DEMO, "--out", "o"], "cropduster fly: error: the following arguments are required: "
                                  "--vehicle"),
    ([*FLY, "--speedup", "-1"], "cropduster fly: error: argument --speedup: --speedup = '-1': "
                                "must be a positive number"),
    ([*FLY, "--autopilot", "apm"], "cropduster fly: error: argument --autopilot: invalid choice: "
                                   "'apm' (choose from 'ardupilot', 'px4')"),
    (["demo", "--bogus", "1"], "cropduster demo: error: unrecognized arguments: --bogus 1"),
    (["demo", "--speedup"], "cropduster demo: error: argument --speedup: expected one argument"),
    (["demo", "--speedup", "x"], "cropduster demo: error: argument --speedup: --speedup = 'x': "
                                 "not a number"),
    ([*REPLAY, "--bogus"], "cropduster replay: error: unrecognized arguments: --bogus"),
    (["replay", "readings.csv"], "cropduster replay: error: the following arguments are "
                                 "required: --mission, --out"),
    ([*REPLAY, "--speedup", "0"], "cropduster replay: error: argument --speedup: --speedup = "
                                  "'0': must be a positive number"),
    ([*SIM, "--bogus"], "cropduster simulate: error: unrecognized arguments: --bogus"),
    (["simulate", "--out", "o"], "cropduster simulate: error: the following arguments are "
                                 "required: MISSION"),
    ([*SIM, "--seed", "x"], "cropduster simulate: error: argument --seed: invalid int value: 'x'"),
    (["bogus"], "cropduster: error: argument COMMAND: invalid choice: 'bogus'"),
])
def test_bad_options_are_one_line_exit_2(tmp_path: Path, monkeypatch, capsys, argv, line) -> None:
    """No usage dump: the one line names the subcommand and the problem; nothing ran."""
    monkeypatch.chdir(tmp_path)
    assert main(argv) == 2
    out, err = capsys.readouterr()
    assert out == "" and err.count("\n") == 1 and err.startswith(line), err
    assert list(tmp_path.iterdir()) == []


def test_help_still_prints_usage(capsys) -> None:
    for cmd in COMMANDS:
        assert main([cmd, "--help"]) == 0
        assert capsys.readouterr().out.startswith(f"usage: cropduster {cmd} ")


def test_usage_errors_and_layout() -> None:
    assert main([]) == 2
    assert main(["simulate"]) == 2  # missing MISSION/--out
    assert main(["--help"]) == 0
    assert {"simulate", "sweep"} <= set(COMMANDS)


def test_console_entry_as_module(tmp_path: Path) -> None:
    """`python -m cropduster` is the same program: exit code and message survive the process."""
    r = subprocess.run([sys.executable, "-m", "cropduster", "simulate", str(EX1), "--out",
                        str(tmp_path / "o"), "--set", "model.dt=-1"],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 2
    assert r.stderr.startswith("cropduster: error: model.dt") and "Traceback" not in r.stderr
