"""Profile the test suite: per test, its wall seconds and the CPU seconds of its process and the
child processes it waited for (planners, emulators), so the flights that only wait on the wall
clock can be told from those that compute. Prints tables; no assertions.

The CPU figure barely moves with the machine's load where the wall figure does: a flight whose
CPU is a small part of its wall time can share the machine with another flight. The flights are
the tests ``tests/conftest.py``'s ``is_flight`` names (FLIGHTS less LIGHT_FLIGHTS).

Usage: python bench/suite.py [PYTEST_ARGS...]   (default: the whole suite, serially, -n 0)
"""

from __future__ import annotations

import json
import os
import resource
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def _cpu_s() -> float:
    """CPU seconds (user + system) of this process and its waited-for children so far."""
    own = resource.getrusage(resource.RUSAGE_SELF)
    kids = resource.getrusage(resource.RUSAGE_CHILDREN)
    return own.ru_utime + own.ru_stime + kids.ru_utime + kids.ru_stime


class SuiteClock:
    """A pytest plugin: each test's wall and CPU seconds over setup, call and teardown."""

    def __init__(self) -> None:
        self.rows: list[dict[str, object]] = []

    @pytest.hookimpl(wrapper=True)
    def pytest_runtest_protocol(self, item: pytest.Item, nextitem: pytest.Item | None):
        wall, cpu = time.monotonic(), _cpu_s()
        try:
            return (yield)
        finally:
            self.rows.append(
                {"test": item.nodeid, "wall_s": time.monotonic() - wall, "cpu_s": _cpu_s() - cpu}
            )


def _table(rows: list[dict], is_flight: Callable[[str], bool]) -> None:
    """The slowest tests and the totals, flights and the rest apart."""
    rows = sorted(rows, key=lambda r: -r["wall_s"])
    print(f"{'wall s':>8} {'cpu s':>8} {'cpu/wall':>8}  test")
    for r in rows[:60]:
        share = r["cpu_s"] / max(r["wall_s"], 1e-9)
        print(f"{r['wall_s']:8.2f} {r['cpu_s']:8.2f} {share:8.2f}  {r['test']}")
    for name, part in (
        ("flights", [r for r in rows if is_flight(r["test"])]),
        ("the rest", [r for r in rows if not is_flight(r["test"])]),
    ):
        wall = sum(r["wall_s"] for r in part)
        cpu = sum(r["cpu_s"] for r in part)
        print(f"{name}: {len(part)} tests, wall {wall:.1f} s, cpu {cpu:.1f} s")


def main(argv: list[str]) -> int:
    """Run pytest with the clock plugin and print the tables (rows also saved as JSON)."""
    sys.path.insert(0, str(ROOT))
    from tests.conftest import is_flight

    clock = SuiteClock()
    args = argv or ["tests"]
    rc = pytest.main(["-n", "0", "-q", "-p", "no:cacheprovider", *args], plugins=[clock])
    out = Path(os.environ.get("SUITE_PROFILE", Path(tempfile.gettempdir()) / "suite-profile.json"))
    out.write_text(json.dumps(clock.rows))
    print(f"\nload average {os.getloadavg()[0]:.1f}; rows in {out}")
    _table(clock.rows, is_flight)
    return int(rc)


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
