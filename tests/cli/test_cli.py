"""The CLI in-process: simulate writes summary + figures; malformed missions exit 2 in one line."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from cropduster.cli.main import COMMANDS, main
from cropduster.plots import node_extent
from cropduster.simulation import closed_loop as simulate_module

ROOT = Path(__file__).resolve().parents[2]
EX1 = ROOT / "missions" / "paper-example-1.toml"
# a short, coarse Example I so the CLI test stays fast
FAST = [
    "--set",
    "model.nx=20",
    "--set",
    "model.ny=20",
    "--set",
    "model.dt=0.01",
    "--set",
    "run.t_end_s=1.0",
    "--set",
    "sensors.mesh=[9, 9]",
    "--set",
    "sensors.period_s=0.05",
]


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
    argv = [
        "simulate",
        str(EX1),
        "--out",
        str(out),
        "--no-control",
        *FAST,
        "--set",
        'run.outputs=["summary.json"]',
    ]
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
        ("control.start_t=0.2", "cropduster: error: control.start_t was renamed control.start_s (seconds)\n"),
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


@pytest.mark.parametrize(
    "argv,line",
    [
        ([*FLY, "--bogus"], "cropduster fly: error: unrecognized arguments: --bogus"),
        (
            ["fly", DEMO, "--out", "o"],
            "cropduster fly: error: the following arguments are required: --vehicle",
        ),
        (
            [*FLY, "--speedup", "-1"],
            "cropduster fly: error: argument --speedup: --speedup = '-1': must be a positive number",
        ),
        (
            [*FLY, "--autopilot", "apm"],
            "cropduster fly: error: argument --autopilot: invalid choice: "
            "'apm' (choose from 'ardupilot', 'px4')",
        ),
        (["demo", "--bogus", "1"], "cropduster demo: error: unrecognized arguments: --bogus 1"),
        (["demo", "--speedup"], "cropduster demo: error: argument --speedup: expected one argument"),
        (
            ["demo", "--speedup", "x"],
            "cropduster demo: error: argument --speedup: --speedup = 'x': not a number",
        ),
        ([*REPLAY, "--bogus"], "cropduster replay: error: unrecognized arguments: --bogus"),
        (
            ["replay", "readings.csv"],
            "cropduster replay: error: the following arguments are required: --mission, --out",
        ),
        (
            [*REPLAY, "--speedup", "0"],
            "cropduster replay: error: argument --speedup: --speedup = '0': must be a positive number",
        ),
        ([*SIM, "--bogus"], "cropduster simulate: error: unrecognized arguments: --bogus"),
        (
            ["simulate", "--out", "o"],
            "cropduster simulate: error: the following arguments are required: MISSION",
        ),
        ([*SIM, "--seed", "x"], "cropduster simulate: error: argument --seed: invalid int value: 'x'"),
        (["bogus"], "cropduster: error: argument COMMAND: invalid choice: 'bogus'"),
    ],
)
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
    r = subprocess.run(
        [
            sys.executable,
            "-m",
            "cropduster",
            "simulate",
            str(EX1),
            "--out",
            str(tmp_path / "o"),
            "--set",
            "model.dt=-1",
        ],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert r.returncode == 2
    assert r.stderr.startswith("cropduster: error: model.dt") and "Traceback" not in r.stderr


@pytest.mark.parametrize(
    "argv,level",
    [
        (["demo", "--help"], 0),
        (["-v", "demo"], 1),
        (["demo", "-v"], 1),
        (["-vv", "demo"], 2),
        (["demo", "--verbose", "-v"], 2),
        (["-v", "fly", DEMO, "--vehicle", "tcp:x:1", "--out", "o"], 1),
    ],
)
def test_verbose_before_or_after_the_command(argv, level) -> None:
    from cropduster.cli.main import build_parser

    args, _ = build_parser().parse_known_args([a for a in argv if a != "--help"])
    assert args.verbose == level


def test_logging_shows_warnings_as_bare_lines_and_info_with_v(capsys) -> None:
    """WARNING reaches stderr as the message alone (the commands' line format); INFO from
    cropduster (a vehicle's STATUSTEXT) only with -v; other libraries stay at WARNING."""
    import logging

    from cropduster.cli.logs import StderrHandler, configure_logging

    link, other = logging.getLogger("cropduster.link.ardupilot"), logging.getLogger("numba.x")
    try:
        configure_logging(0)
        link.info("vehicle 1: PreArm: waiting for home")
        link.warning("vehicle %s: pump by DO_SET_SERVO", 1)
        assert capsys.readouterr().err == "vehicle 1: pump by DO_SET_SERVO\n"
        configure_logging(1)
        link.info("vehicle 1: PreArm: waiting for home")
        logging.getLogger("cropduster_sim.vehicle").info("emulator event")
        other.info("not ours")
        assert capsys.readouterr().err == "vehicle 1: PreArm: waiting for home\nemulator event\n"
        configure_logging(0)
        assert sum(isinstance(h, StderrHandler) for h in logging.getLogger().handlers) == 1
    finally:
        configure_logging(0)


def test_a_mission_copied_without_its_side_files_names_the_folder(tmp_path: Path, capsys) -> None:
    copied = tmp_path / "demo-field.toml"
    copied.write_text((ROOT / "missions" / "demo-field.toml").read_text())
    assert main(["simulate", str(copied), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("cropduster: error: field.file = ")
    assert (
        f"looked for in {tmp_path / 'fields'} (a relative path is taken from the mission file's folder" in err
    )
    assert not (tmp_path / "o").exists()


def test_fly_sensors_file_missing_is_one_line_before_connecting(tmp_path: Path, monkeypatch, capsys) -> None:
    monkeypatch.chdir(tmp_path)
    argv = [*FLY, "--sensors", "file:none.csv", "--connect-timeout", "0.1"]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert err == "cropduster: error: --sensors = 'file:none.csv': cannot read: No such file or directory\n"
    assert list(tmp_path.iterdir()) == []  # refused before the run directory was made


def _readings_csv(path: Path) -> Path:
    path.write_text("sensor,t,x_m,y_m,value\n3,4.0,1.0,2.0,0.5\n1,0.5,10.0,20.0,1.5\n2,2.0,5.0,5.0,oops\n")
    return path


def test_fly_sensors_file_is_played_on_the_mission_clock(tmp_path: Path) -> None:
    """Each row reaches the service's queue once the mission clock passes its receive time, in
    time order; a row that is not a reading arrives as Malformed; the task is awaited at the end."""
    import asyncio
    from types import SimpleNamespace

    from cropduster.cli.running import load_feed, play_feed
    from cropduster.sensors import Reading
    from cropduster.sensors.ingest import Malformed, ReadingQueue

    rows = load_feed("--sensors", _readings_csv(tmp_path / "r.csv"))
    assert [t for t, _ in rows] == [0.5, 2.0, 4.0]

    class Clock:  # mission seconds, advanced only by sleeping
        now_s = 0.0

        async def sleep_until(self, t_s: float) -> None:
            self.now_s = max(self.now_s, t_s)
            await asyncio.sleep(0)

    clock = Clock()
    queue = ReadingQueue(clock=lambda: clock.now_s)
    asyncio.run(play_feed(rows)(SimpleNamespace(clock=clock, queue=queue)))
    got = queue.drain_timed()
    assert [t for t, _ in got] == [0.5, 2.0, 4.0]
    assert isinstance(got[0][1], Reading) and got[0][1].sensor == 1 and got[0][1].value == 1.5
    assert isinstance(got[1][1], Malformed) and isinstance(got[2][1], Reading)


def test_fly_with_starts_tasks_when_ready_and_awaits_them(monkeypatch) -> None:
    import asyncio

    from cropduster.cli import running
    from cropduster.service import lifecycle as core

    seen: list[str] = []

    async def fake_fly(cfg, *, ready=None, connecting=None):
        ready("svc")
        await asyncio.sleep(0.05)
        return "done"

    async def task(svc):
        seen.append(f"started with {svc}")
        try:
            await asyncio.sleep(10)
        finally:
            seen.append("stopped")

    monkeypatch.setattr(core, "fly", fake_fly)
    assert asyncio.run(running.fly_with(None, [task], ready=lambda s: seen.append("ready"))) == "done"
    assert seen == ["ready", "started with svc", "stopped"]


def test_progress_line_in_place_on_a_terminal_plain_otherwise() -> None:
    import io
    from types import SimpleNamespace

    from cropduster.cli.progress import PLAIN_EVERY_S, TTY_EVERY_S, ProgressLine, progress_text

    def drone(armed: bool, alt_m: float | None):
        return SimpleNamespace(link=SimpleNamespace(state=SimpleNamespace(armed=armed, alt_m=alt_m)))

    svc = SimpleNamespace(
        drones=[drone(True, 4.0), drone(True, 0.1), drone(False, None), drone(True, 3.9)],
        series={"amount_estimate": [3.0, 8.4123]},
        duration_s=600.0,
        t=123.4,
        clock=SimpleNamespace(now=lambda: 123.9),
    )
    assert progress_text(svc) == (
        "cropduster demo: t = 123 / 600 s, 2/4 drones airborne, estimated pest 8.41"
    )
    svc.clock.now = lambda: 160.0  # a planner that lags: its tick's time, and by how much
    assert progress_text(svc).startswith("cropduster demo: t = 123 / 600 s (37 s behind the clock), 2/4")
    svc.series["amount_estimate"] = []
    assert progress_text(svc).endswith("2/4 drones airborne, no estimate yet")

    plain = io.StringIO()
    line = ProgressLine(plain)
    line.show("a")
    line.show("b")
    line.end()
    assert plain.getvalue() == "a\nb\n" and line.every_s == PLAIN_EVERY_S

    class Tty(io.StringIO):
        def isatty(self) -> bool:
            return True

    tty = Tty()
    line = ProgressLine(tty)
    line.show("a")
    line.show("b")
    line.end()
    line.end()
    assert tty.getvalue() == "\ra\x1b[K\rb\x1b[K\n" and line.every_s == TTY_EVERY_S


def test_a_log_line_ends_the_progress_line_first(capsys) -> None:
    """On a terminal a warning printed while the progress line shows starts on a line of its
    own; once the line is closed, log lines no longer touch it."""
    import io
    import logging

    from cropduster.cli.logs import configure_logging
    from cropduster.cli.progress import ProgressLine

    class Tty(io.StringIO):
        def isatty(self) -> bool:
            return True

    configure_logging(0)
    tty = Tty()
    line = ProgressLine(tty)
    line.show("t = 10 s")
    logging.getLogger("cropduster.link.ardupilot").warning("vehicle 2: no progress")
    line.show("t = 20 s")
    line.close()
    logging.getLogger("cropduster.link.ardupilot").warning("after")
    assert tty.getvalue() == "\rt = 10 s\x1b[K\n\rt = 20 s\x1b[K\n"
    assert capsys.readouterr().err == "vehicle 2: no progress\nafter\n"


def test_demo_default_mission_is_the_repositorys_demo_field() -> None:
    from cropduster.cli.demo import DEMO_MISSION

    assert DEMO_MISSION == ROOT / "missions" / "demo-field.toml" and DEMO_MISSION.is_file()


def test_replay_names_commands_and_results() -> None:
    from cropduster.cli.replay import mavlink_name

    assert mavlink_name("MAV_CMD", 22) == "MAV_CMD_NAV_TAKEOFF"
    assert mavlink_name("MAV_RESULT", 4) == "MAV_RESULT_FAILED"
    assert mavlink_name("MAV_RESULT", 999) == "MAV_RESULT 999"
