"""One observed vehicle's track (cropduster.observer.track): what the world takes as its
position and pump between, beyond and across gaps in its telemetry, and the gaps it records."""

from __future__ import annotations

import math

import pytest

from cropduster.observer.track import PumpRange, Track


def track(gap_s: float = 3.0, payload: float = 8.0) -> Track:
    return Track(1, PumpRange(9, 1000.0, 2000.0, 22), gap_s, payload, refill_s=120.0)


def test_positions_are_linear_between_samples_and_the_pump_holds_its_last_pwm():
    tr = track()
    for k in range(5):
        tr.add_position(float(k), 10.0 * k, 0.0)
    tr.add_pump(0.0, 1000.0)
    tr.add_pump(2.0, 1750.0)
    assert tr.position_at(2.5) == pytest.approx((25.0, 0.0))
    assert tr.pump_at(1.9) == 0.0 and tr.pump_at(2.0) == pytest.approx(0.75)
    assert tr.pump_at(3.9) == pytest.approx(0.75)
    assert tr.pump_at(4.2) == 0.0  # past the last position sample: nothing is known


def test_a_silence_longer_than_gap_s_is_no_spray_and_one_gap_in_the_record():
    tr = track(gap_s=3.0)
    tr.add_pump(0.0, 2000.0)
    for t in (0.0, 1.0, 2.0, 12.0, 13.0):  # 10 s without a frame
        tr.add_position(t, 0.0, 0.0)
    steps = [0.2 * k for k in range(1, 66)]
    for t in steps:
        tr.stepped(t)
    assert all(tr.pump_at(t) == 1.0 for t in steps if t <= 2.0 or 12.0 <= t <= 13.0)
    assert all(tr.pump_at(t) == 0.0 and math.isnan(tr.position_at(t)[0]) for t in steps if 2.0 < t < 12.0)
    (gap,) = tr.gaps
    assert gap.from_s == 2.0 and gap.to_s == pytest.approx(12.0)


def test_a_late_stream_the_world_went_on_without_is_a_gap_too():
    """The world stepped past the last sample (the vehicle was silent); the samples for those
    times arrive afterwards: the steps taken without them are the gap, and nothing is sprayed
    for them although the late frames show the pump on."""
    tr = track(gap_s=3.0)
    tr.add_pump(0.0, 2000.0)
    tr.add_position(0.0, 0.0, 0.0)
    tr.add_position(1.0, 0.0, 0.0)
    taken = [round(0.2 * k, 1) for k in range(1, 16)]  # to 3.0 s: beyond the last sample
    sprayed = [tr.pump_at(t) for t in taken]
    for t in taken:
        tr.stepped(t)
    for t in (2.0, 3.0, 4.0):  # late
        tr.add_position(t, 0.0, 0.0)
    tr.stepped(3.2)
    assert sprayed == [1.0] * 5 + [0.0] * 10
    (gap,) = tr.gaps
    assert gap.from_s == 1.0 and gap.to_s == pytest.approx(3.2)


def test_the_tank_runs_dry_after_the_payload_and_the_crew_refills_it_at_home():
    tr = track(payload=0.8)
    tr.add_pump(0.0, 2000.0)
    for k in range(1700):  # 170 s standing disarmed at its first position (home)
        tr.add_position(0.1 * k, 0.0, 0.0)
    dt_model = 0.002  # 0.2 s at time_scale_s 100
    steps = 0
    while tr.pump_at(1.0) > 0:
        tr.spend(tr.pump_at(1.0), 4.0, dt_model)
        steps += 1
    assert steps == 100  # 0.8 / (4 x 0.002): 20 s of full pump
    assert not tr.crew(30.0)  # disarmed at home: the wait starts
    assert not tr.crew(149.0)
    assert tr.crew(150.0) and tr.left == 0.8
