"""The pump's flow calibration: PWM -> L/min -> PWM round trip, and tables that are refused."""

from __future__ import annotations

import numpy as np
import pytest

from cropduster.errors import ConfigError
from cropduster.record.calibration import FlowCalibration

PAIRS = [[1100, 0.0], [1300, 0.9], [1500, 2.1], [1700, 3.6], [1900, 4.4]]


def test_round_trip_pwm_to_flow_to_pwm_within_one_microsecond():
    cal = FlowCalibration.from_pairs(PAIRS)
    for pwm in np.linspace(1100.0, 1900.0, 8001):
        back = cal.pwm_for(float(cal.flow_l_min(pwm)))
        assert abs(back - pwm) < 1.0, pwm
    assert cal.pwm_for(2.1) == pytest.approx(1500.0, abs=1e-9)


def test_flow_is_the_measured_pairs_and_linear_between_them():
    cal = FlowCalibration.from_pairs(PAIRS)
    assert cal.flow_l_min([1100, 1300, 1500, 1700, 1900]).tolist() == [0.0, 0.9, 2.1, 3.6, 4.4]
    assert float(cal.flow_l_min(1400)) == pytest.approx(1.5)
    assert float(cal.flow_l_min(1000)) == 0.0  # below the table: pump off
    assert float(cal.flow_l_min(2000)) == 4.4  # above it: saturated at the last measured flow
    assert float(cal.flow_m3_s(1500)) == pytest.approx(2.1e-3 / 60)
    assert cal.max_l_min == 4.4


@pytest.mark.parametrize(
    "pairs, key, words",
    [
        (
            [[1100, 0.0], [1300, 0.9], [1250, 1.5]],
            "vehicles.flow_calibration[2]",
            "not monotone: PWM must increase past pair [1] = [1300, 0.9]",
        ),
        (
            [[1100, 0.0], [1300, 0.9], [1500, 0.9]],
            "vehicles.flow_calibration[2]",
            "not monotone: flow must increase past pair [1] = [1300, 0.9]",
        ),
        (
            [[1100, 0.0], [1300, 1.2], [1500, 1.0], [1700, 2.0]],
            "vehicles.flow_calibration[2]",
            "not monotone: flow must increase past pair [1] = [1300, 1.2]",
        ),
        ([[1100, 0.0]], "vehicles.flow_calibration", "needs at least 2 pairs"),
        ([[1100, 0.0], [1300]], "vehicles.flow_calibration[1]", "must be a pair"),
        ([[1100, 0.0], [1300, "x"]], "vehicles.flow_calibration[1]", "must be two numbers"),
        ([[1100, 0.0], [3000, 1.0]], "vehicles.flow_calibration[1]", "PWM must be in [500, 2500] us"),
        ([[1100, -0.1], [1300, 1.0]], "vehicles.flow_calibration[0]", "flow must be a finite number"),
        ([[1100, 0.0], [1300, float("nan")]], "vehicles.flow_calibration[1]", "flow must be a finite number"),
        ("1100:0", "vehicles.flow_calibration", "must be a list of [pwm_us, l_min] pairs"),
    ],
)
def test_a_bad_table_is_refused_in_one_line_naming_the_pair(pairs, key, words):
    with pytest.raises(ConfigError) as e:
        FlowCalibration.from_pairs(pairs)
    msg = str(e.value)
    assert "\n" not in msg
    assert msg.startswith(f"{key} = ")
    assert words in msg


def test_the_non_monotone_pair_is_shown_as_written():
    with pytest.raises(ConfigError) as e:
        FlowCalibration.from_pairs([[1100, 0], [1300, 1.2], [1500, 1.0]])
    assert str(e.value) == (
        "vehicles.flow_calibration[2] = [1500, 1]: not monotone: flow must "
        "increase past pair [1] = [1300, 1.2]"
    )


def test_a_flow_outside_the_table_has_no_pwm():
    cal = FlowCalibration.from_pairs(PAIRS)
    for flow in (-0.1, 4.5, float("inf")):
        with pytest.raises(ConfigError, match=r"outside the calibration's range \[0, 4.4\] L/min"):
            cal.pwm_for(flow)
