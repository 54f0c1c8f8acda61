"""How the as-applied map reads the pump's reports: a SERVO_OUTPUT_RAW level counts from the
previous report (the emulator's pump: a command landing between two physics steps sets the
next step's flow, reported at that step's end), and reports inside a telemetry gap do not place
the gap's litres on the map."""

from __future__ import annotations

import numpy as np
import pytest

from cropduster.record.as_applied import MAX_GAP_S, REPORT_REACH_S, build_as_applied
from cropduster.record.flightlog import DroneLog
from cropduster.record.synthetic import straight_pass
from tests.record.test_record_as_applied import ORIGIN, flown, job

L_MIN = 2.0  # the test job's flow at 1500 us (test_record_as_applied.CAL)


def test_a_reported_level_counts_from_the_previous_report(tmp_path):
    # 20 Hz reports, the pump off (1100 us) until the report at 5 s shows it at 1500 us
    samples = straight_pass((50, 50), 90, 5.0, 10.0, 1500, rate_hz=20.0, pwm_off=1100, lead_s=5.0)
    assert [s.pwm for s in samples[99:101]] == [1100, 1500]
    a = build_as_applied([flown(tmp_path, samples)], job())
    assert a.total_l == pytest.approx(L_MIN / 60 * (10.0 - 4.95), rel=1e-9)
    # an exact log (an emulator's own) changes at its sample's time
    t = np.array([s.t_s for s in samples])
    en = np.array([(s.east_m, s.north_m) for s in samples])
    exact = DroneLog.from_local(1, ORIGIN, t, en, np.array([s.pwm for s in samples]))
    assert build_as_applied([exact], job()).total_l == pytest.approx(L_MIN / 60 * 5.0, rel=1e-9)


def test_a_level_reaches_back_no_farther_than_report_reach_s(tmp_path):
    samples = straight_pass((50, 50), 90, 5.0, 10.0, 1500, rate_hz=20.0, pwm_off=1100, lead_s=5.0)
    quiet = [s for s in samples if not 4.0 < s.t_s < 5.0]  # no report for a second before 5 s
    a = build_as_applied([flown(tmp_path, quiet)], job())
    assert a.total_l == pytest.approx(L_MIN / 60 * (5.0 + REPORT_REACH_S), rel=1e-9)


def test_pump_reports_inside_a_position_gap_leave_its_litres_unplaced():
    """Fixes 10 s apart (a telemetry gap, over MAX_GAP_S) with the pump reported at 20 Hz all
    through: the gap's litres are counted unplaced, not laid along the guessed line."""
    t_fix = np.r_[np.arange(0.0, 10.001, 0.2), np.arange(20.0, 30.001, 0.2)]
    en = np.column_stack([50.0 + 5.0 * t_fix, np.full(len(t_fix), 50.0)])
    log = DroneLog.from_local(1, ORIGIN, t_fix, en, np.full(len(t_fix), 1500.0))
    log.pump_t_s = np.arange(0.0, 30.001, 0.05)
    log.pump_wall_s = log.pump_t_s.copy()
    log.pump_pwm = np.full(len(log.pump_t_s), 1500.0)
    log.pump_sampled = True
    assert 10.0 > MAX_GAP_S
    a = build_as_applied([log], job())
    assert a.unplaced_l == pytest.approx(L_MIN / 60 * 10.0, rel=1e-9)
    assert float(a.grid.litres.sum()) == pytest.approx(L_MIN / 60 * 20.0, rel=1e-9)
