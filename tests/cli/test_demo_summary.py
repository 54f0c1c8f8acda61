"""The demo's closing screen: readable rows from summary.json and readings.csv, a WARNING when
the command lag exceeds its healthy bound (vehicles.link_timeout_s)."""

from __future__ import annotations

import csv
from pathlib import Path

from cropduster.cli.demo_report import reading_verdicts, summary_screen
from cropduster.service.rundir import READING_COLUMNS


def _summary(p99: float) -> dict:
    return {
        "mission": "demo-field",
        "t_end_s": 600.0,
        "stopped_by": "duration",
        "ticks": 3001,
        "t": [0.0, 40.0, 80.0, 120.0],
        "amount_truth": [4.0, 10.0, 8.0, 2.0],
        "amount_uncontrolled": [4.0, 10.0, 12.0, 16.0],
        "amount_estimate": [1.0, 11.0, 8.0, 2.5],  # errors from t = 40 s: 10 %, 0 %, 25 %
        "readings_received": 20,
        "readings_missed": 3,
        "lag_s": {"median": 0.05, "p99": p99, "max": 2 * p99},
    }


def _readings(path: Path) -> Path:
    rows = (
        [("accepted", "")] * 12
        + [("rejected", "outside")] * 3
        + [("rejected", "negative")]
        + [("rejected", "malformed: not JSON"), ("rejected", "malformed: value: 'x'")]
    )
    with open(path, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(READING_COLUMNS)
        for k, (status, why) in enumerate(rows):
            w.writerow([k, 0, k, 1.0, 2.0, 0.5, status, why])
    return path


def _screen(tmp_path: Path, p99: float) -> list[str]:
    verdicts = reading_verdicts(_readings(tmp_path / "readings.csv"))
    return summary_screen(
        _summary(p99),
        verdicts,
        drones=4,
        wall_s=71.0,
        errors=0,
        link_timeout_s=1.0,
        start_s=40.0,
        out=tmp_path,
    ).splitlines()


def _row(lines: list[str], label: str) -> list[str]:
    (line,) = [ln for ln in lines if ln.strip().startswith(label + "  ")]
    return line.strip()[len(label) :].split()


def test_screen_rows(tmp_path: Path) -> None:
    lines = _screen(tmp_path, p99=0.4)
    assert _row(lines, "flown (the world's truth)") == ["10", "2", "0.200"]
    assert _row(lines, "the same world without control") == ["16", "16", "1.000"]
    assert _row(lines, "flown (the planner's estimate)") == ["11", "2.5", "0.227"]
    assert _row(lines, "median error") == ["10.0", "%"]
    assert _row(lines, "worst error") == ["25.0", "%", "at", "t", "=", "120", "s"]
    assert _row(lines, "readings received") == ["20"]
    assert _row(lines, "accepted") == ["12"]
    assert _row(lines, "rejected: outside") == ["3"]
    assert _row(lines, "rejected: malformed") == ["2"]
    assert _row(lines, "rejected: negative") == ["1"]
    assert _row(lines, "arrived after the last tick (not read)") == ["2"]  # 20 - 18 logged
    assert _row(lines, "sensor samples that never arrived")[0] == "3"
    assert _row(lines, "p99 lag") == ["0.40", "s"]
    assert _row(lines, "healthy: below vehicles.link_timeout_s") == ["1.00", "s"]
    assert not any("WARNING" in ln for ln in lines)
    assert not any("{" in ln for ln in lines)  # no raw dicts
    # aligned: every value column of the pest table ends at the same character
    table = [ln for ln in lines if ln.startswith("    flown") or ln.startswith("    the same")]
    assert len({len(ln) for ln in table}) == 1


def test_screen_warns_when_lag_exceeds_link_timeout(tmp_path: Path) -> None:
    lines = _screen(tmp_path, p99=27.44)
    (warn,) = [ln for ln in lines if "WARNING" in ln]
    assert warn.strip().startswith("WARNING: command lag p99 27.44 s exceeds vehicles.link_timeout_s = 1 s")


def test_fly_and_replay_name_the_readings_by_verdict() -> None:
    from cropduster.cli.fly import readings_text

    assert (
        readings_text({"accepted": 90953, "negative": 5, "outside": 7})
        == "accepted 90953, rejected 12 (outside 7, negative 5)"
    )
    assert readings_text({"accepted": 3}) == "accepted 3, rejected 0"


def test_screen_shows_each_drones_refills_and_queue(tmp_path: Path) -> None:
    """summary.json's `refills` and `refill_queue_s`, one row per drone; none without refills."""
    s = _summary(0.4) | {"refills": [2, 1], "refill_queue_s": [12.4, 0.0]}
    verdicts = reading_verdicts(_readings(tmp_path / "readings.csv"))
    kw = dict(drones=2, wall_s=71.0, errors=0, link_timeout_s=1.0, start_s=40.0, out=tmp_path)
    lines = summary_screen(s, verdicts, **kw).splitlines()
    assert any(ln.strip() == "refills at the station (3 in all)" for ln in lines)
    assert _row(lines, "drone 1: refills, queue") == ["2,", "12", "s"]
    assert _row(lines, "drone 2: refills, queue") == ["1,", "0", "s"]
    assert not any("refills" in ln for ln in summary_screen(_summary(0.4), verdicts, **kw).splitlines())
