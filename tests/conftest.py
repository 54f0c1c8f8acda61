"""Shared test fixtures: a seeded random generator and floating-point errors raised, not ignored;
Hypothesis profiles for the fuzz tests (bounded and derandomised in CI, ``--fuzz-long`` for more)."""

from __future__ import annotations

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


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    if config.getoption("--fuzz-long"):  # long runs take what they take; an hour still ends a hang
        for item in items:
            if item.path.name == "test_fuzz.py":
                item.add_marker(pytest.mark.timeout(3600))


@pytest.fixture(autouse=True)
def _strict_floats():
    old = np.seterr(all="raise", under="ignore")
    yield
    np.seterr(**old)


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(20261213)


@pytest.fixture(scope="session")
def demo_plan(tmp_path_factory) -> Path:
    """`cropduster plan missions/demo-field.toml` in every format, once for the session: the files
    test_missionfiles reads and test_missionfiles_flight uploads and flies (one closed loop, not two)."""
    from cropduster.cli.main import main

    out = tmp_path_factory.mktemp("demo-plan")
    assert (
        main(
            [
                "plan",
                str(Path(__file__).resolve().parents[1] / "missions" / "demo-field.toml"),
                "--out",
                str(out),
            ]
        )
        == 0
    )
    return out
