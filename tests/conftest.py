"""Shared test fixtures: a seeded random generator and floating-point errors raised, not ignored;
Hypothesis profiles for the fuzz tests (bounded and derandomised in CI, ``--fuzz-long`` for more)."""

from __future__ import annotations

import contextlib
import fcntl
import os
import subprocess
import sys
import tempfile
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, settings

FUZZ_LONG_FACTOR = 50  # --fuzz-long runs this many times the CI examples of every fuzz test
_FUZZ = dict(deadline=None, suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])
settings.register_profile("ci", max_examples=100, derandomize=True, database=None, **_FUZZ)
settings.register_profile("fuzz-long", max_examples=100 * FUZZ_LONG_FACTOR, **_FUZZ)


def pytest_addoption(parser: pytest.Parser) -> None:
    parser.addoption(
        "--fuzz-long",
        action="store_true",
        help=f"fuzz tests with {FUZZ_LONG_FACTOR}x their CI examples, random seeds",
    )


def pytest_configure(config: pytest.Config) -> None:
    settings.load_profile("fuzz-long" if config.getoption("--fuzz-long") else "ci")


SHARED_RUNS = ("demo_run", "demo_plan")  # session fixtures: their tests run on one worker
# tests that fly vehicles or a planner on the wall clock at a speedup and keep a core busy while
# they do: with pytest-xdist they form one group, run one after another on one worker (they see
# the machine they see serially), first, beside the tests that only compute
FLIGHTS = (
    "tests/service/",
    "tests/onboard/",
    "tests/link/",
    "tests/sim/",
    "tests/observer/",
    "tests/missionfiles/test_missionfiles_f",
    "tests/cli/test_demo",
    "tests/record/",
    "tests/weather/test_wind_fly.py",
    "tests/weather/test_wind_link.py",
    "tests/weather/test_wind_station.py",
    "tests/config/test_job_config.py",
    "tests/web/test_web_live.py",
    "tests/web/test_web_view_demo.py",
    "tests/web/test_web_replay.py",
    "tests/test_refills_fly.py",
    "tests/test_refills_confirm.py",
    "tests/test_refills_arrive.py",
    "tests/test_refills_sitl.py",
    "tests/web/test_web_browser.py",
    "tests/sensors/test_sensor_trust.py",
    "tests/sensors/test_sensor_hostile.py",
    "tests/test_safety_guard.py",
)
# flights that mostly wait: under 0.25 CPU-s per wall second (bench/suite.py, in-process
# emulators and pymavlink peers, no planner process), so they run on any worker beside the rest
LIGHT_FLIGHTS = (
    "tests/link/test_link_ardupilot.py",
    "tests/link/test_link_sitl.py",
    "tests/link/test_codec.py",
    "tests/link/test_link_tlog.py",
    "tests/missionfiles/test_missionfiles_flight.py",
    "tests/missionfiles/test_missionfiles_fence.py",
    "tests/onboard/test_onboard_ftp.py",
    "tests/onboard/test_onboard_prepare.py",
    "tests/onboard/test_onboard_guard.py",
    "tests/sim/test_sim_guided.py",
    "tests/sim/test_sim_spray.py",
    "tests/sim/test_sim_mission.py",
    "tests/sim/test_sim_robust.py",
    "tests/sim/test_sim_world.py",
    "tests/sim/test_sim_ardupilot.py",
    "tests/sim/test_sim_fidelity.py",
    "tests/sim/test_sim_framing.py",
    "tests/record/test_record_pump_table.py",
    "tests/record/test_record_as_applied.py",
    "tests/record/test_record_calibration.py",
    "tests/record/test_record_files.py",
    "tests/record/test_record_job.py",
)


def is_flight(nodeid: str) -> bool:
    """A test of FLIGHTS that is not a light one."""
    return nodeid.startswith(FLIGHTS) and not nodeid.startswith(LIGHT_FLIGHTS)


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    # pytest-xdist's loadgroup: the flights (and the demo run they share) are one group, first;
    # any other file's tests stay on one worker (its module fixtures run once), and the tests of
    # a shared session run go with it wherever their files are
    for item in items:
        shared = next((f for f in SHARED_RUNS if f in getattr(item, "fixturenames", ())), None)
        flight = is_flight(item.nodeid) or shared == "demo_run"
        item.add_marker(
            pytest.mark.xdist_group("flights" if flight else shared or item.nodeid.split("::")[0])
        )
    items.sort(key=lambda item: not is_flight(item.nodeid))  # stable: the flights' group first
    if config.getoption("--fuzz-long"):  # long runs take what they take; an hour still ends a hang
        for item in items:
            if item.path.name == "test_fuzz.py":
                item.add_marker(pytest.mark.timeout(3600))


QUIET_FIXTURES = ("demo_run",)  # they take `quiet_lock` exclusively while they run their flight


def _lock_path(run: str, name: str) -> Path:
    return Path(tempfile.gettempdir()) / f"cropduster-{name}-{run}.lock"


@contextlib.contextmanager
def quiet_lock(run: str, exclusive: bool) -> Iterator[None]:
    """The machine for one test alone (`exclusive`) or shared with the others: a readers-writer
    lock over the run's workers, with a turnstile so that a waiting exclusive test is not passed
    by the shared ones queued behind it. The demo's session run takes it exclusively: its planner
    and emulator at 10x need most of the 2 cores, and beside another worker's numerics the
    planner fell behind its clock and the record's comparison with the truth lost its ground.
    """
    with open(_lock_path(run, "turnstile"), "w") as gate, open(_lock_path(run, "quiet"), "w") as lock:
        fcntl.flock(gate, fcntl.LOCK_EX)
        try:
            if not exclusive:
                fcntl.flock(gate, fcntl.LOCK_UN)
            fcntl.flock(lock, fcntl.LOCK_EX if exclusive else fcntl.LOCK_SH)
        finally:
            fcntl.flock(gate, fcntl.LOCK_UN)
        try:
            yield
        finally:
            fcntl.flock(lock, fcntl.LOCK_UN)


@pytest.hookimpl(wrapper=True)
def pytest_runtest_protocol(item: pytest.Item, nextitem: pytest.Item | None):
    """Under pytest-xdist, every test but those of QUIET_FIXTURES (which take it exclusively
    themselves) holds `quiet_lock` shared through its setup, call and teardown, and a flight
    (`is_flight`) then holds a lock shared by the run's workers: one flight at a time under any
    scheduling (with loadgroup their one group already runs them one by one)."""
    run = os.environ.get("PYTEST_XDIST_TESTRUNUID")
    if run is None:
        return (yield)
    quiet = any(f in getattr(item, "fixturenames", ()) for f in QUIET_FIXTURES)
    with contextlib.nullcontext() if quiet else quiet_lock(run, exclusive=False):
        if not is_flight(item.nodeid):
            return (yield)
        with open(_lock_path(run, "flights"), "w") as lock:
            fcntl.flock(lock, fcntl.LOCK_EX)
            try:
                return (yield)
            finally:
                fcntl.flock(lock, fcntl.LOCK_UN)


@pytest.fixture(autouse=True)
def _strict_floats():
    old = np.seterr(all="raise", under="ignore")
    yield
    np.seterr(**old)


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(20261213)


@pytest.fixture(scope="session")
def demo_run(tmp_path_factory) -> tuple[Path, subprocess.CompletedProcess[str]]:
    """`cropduster demo --out DIR` at its defaults, once for the session: its run directory and
    its completed process, read (never changed) by the tests of the screen, the summary and the
    application record. Under pytest-xdist it flies with the machine to itself (`quiet_lock`)."""
    out = tmp_path_factory.mktemp("demo-run") / "demo"
    run = os.environ.get("PYTEST_XDIST_TESTRUNUID")
    with contextlib.nullcontext() if run is None else quiet_lock(run, exclusive=True):
        r = subprocess.run(
            [sys.executable, "-m", "cropduster", "demo", "--out", str(out)],
            capture_output=True,
            text=True,
            timeout=600,
        )
    return out, r


@pytest.fixture(scope="session")
def demo_plan(tmp_path_factory) -> Path:
    """`cropduster plan missions/demo-field.toml` in every format, once for the session: the files
    test_missionfiles reads and test_missionfiles_flight uploads and flies (one closed loop, not two).
    One tank per drone (`vehicles.refill_below = 0`: the dry-tank cycle, no refill in 600 s), the
    plan ArduCopter SITL flew (docs/autopilot-notes.md#a-planned-sortie-on-sitl); the refill
    sorties are tests/missionfiles/test_missionfiles_refill.py's."""
    from cropduster.cli.main import main

    out = tmp_path_factory.mktemp("demo-plan")
    assert (
        main(
            [
                "plan",
                str(Path(__file__).resolve().parents[1] / "missions" / "demo-field.toml"),
                "--out",
                str(out),
                "--set",
                "vehicles.refill_below=0",
            ]
        )
        == 0
    )
    return out


@pytest.fixture(scope="session")
def metre_plan(tmp_path_factory) -> Path:
    """demo_plan's plan dosed per metre (`[plan] dose = "metre"`): each spray leg's PWM its rate
    per metre at the sortie's CDG_DOSE_SPD, which the pump guard scales by ground speed."""
    from cropduster.cli.main import main

    out = tmp_path_factory.mktemp("metre-plan")
    demo = Path(__file__).resolve().parents[1] / "missions" / "demo-field.toml"
    args = [
        "plan",
        str(demo),
        "--out",
        str(out),
        "--set",
        "vehicles.refill_below=0",
        "--set",
        "plan.dose=metre",
    ]
    assert main(args) == 0
    return out
