"""Reading validation: each bad reading rejected with its reason, every valid one around it kept."""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np
import pytest

from cropduster.config import ConfigError, load_mission
from cropduster.estimator.evaluation import square_mission as case
from cropduster.estimator.filter import Estimator
from cropduster.sensors import REJECT_REASONS, Reading, ReadingValidator, encode
from cropduster.sensors.registry import SensorRegistry
from cropduster.service.lifecycle import Service
from cropduster.service.options import ServiceConfig
from tests.service_helpers import readings_rows, write_mission

# field: 100 m x 50 m (scale 100: 1 x 0.5 model units); period 2 s, so max age 20 s, tolerance 2 s
NOISE = 0.1


def _mission():
    return case(scale=100.0, ts=100.0, width=1.0, height=0.5, period=0.02, noise=NOISE, nx=20, mesh=4)


def _unbound(m=None, *, count_gaps=False):
    """A validator of the rules besides the registry's: ids 0..99 registered as mobile (bound to
    no position), so readings may sit anywhere in the field (tests/sensors/test_sensor_trust.py tests
    the registry itself)."""
    reg = SensorRegistry.from_positions(np.zeros((0, 2)), 1.0, mobile=range(100))
    return ReadingValidator(m or _mission(), count_gaps=count_gaps, registry=reg)


def _raw(sensor, t, x, y, v):
    """A reading object that skipped Reading's own checks (e.g. built by a foreign decoder)."""
    return SimpleNamespace(sensor=sensor, t=t, x_m=x, y_m=y, value=v)


BAD = [
    ("non-finite", _raw(90, 100.0, 10.0, 10.0, math.nan)),
    ("non-finite", _raw(91, math.inf, 10.0, 10.0, 1.0)),
    ("non-finite", _raw(92, 100.0, None, 10.0, 1.0)),
    ("non-finite", "not a reading"),
    ("outside", Reading(93, 100.0, 150.0, 10.0, 1.0)),
    ("outside", Reading(94, 100.0, 10.0, -0.5, 1.0)),
    ("future", Reading(95, 100.0 + 2.5, 10.0, 10.0, 1.0)),
    ("stale", Reading(96, 100.0 - 20.5, 10.0, 10.0, 1.0)),
    ("duplicate", Reading(1, 98.0, 20.0, 20.0, 1.0)),
    ("out-of-order", Reading(1, 97.0, 20.0, 20.0, 1.0)),
    ("negative", Reading(97, 100.0, 10.0, 10.0, -3.01 * NOISE)),
]


def test_each_bad_reading_rejected_with_its_reason_and_the_valid_ones_kept():
    v = _unbound()
    first = [
        Reading(1, 98.0, 20.0, 20.0, 1.0),
        Reading(2, 100.0, 30.0, 20.0, 2.0),
        Reading(3, 100.0, 30.0, 30.0, 2.0),
    ]
    got = v.check(first, t_s=100.0)  # median 100: the offset is 0
    assert len(got.accepted) == 3 and not got.rejected and v.offset_s == 0.0
    good = [Reading(10 + k, 100.0, 5.0 + 10 * k, 25.0, 0.5 * k) for k in range(5)]
    good.append(Reading(20, 100.0, 40.0, 40.0, -2.99 * NOISE))  # negative, but within the noise
    good.append(Reading(21, 101.9, 40.0, 40.0, 1.0))  # ahead of now, within the tolerance
    good.append(Reading(22, 100.0, 100.0, 50.0, 1.0))  # on the boundary: inside
    batch = []
    for k, (_, bad) in enumerate(BAD):
        batch.append(bad)
        batch.append(good[k % len(good)] if k < len(good) else Reading(30 + k, 100.0, 50.0, 10.0, 1.0))
    got = v.check(batch, t_s=100.0)
    assert [reason for _, reason in got.rejected] == [reason for reason, _ in BAD]
    assert [r for r, _ in got.rejected] == [bad for _, bad in BAD]
    assert len(got.accepted) == len(BAD) and set(good) <= set(got.accepted) | set(good[len(BAD) :])
    assert v.counts["accepted"] == 3 + len(BAD)
    for reason in REJECT_REASONS:
        assert v.counts[reason] == sum(r == reason for r, _ in BAD), reason
    # mission times: offset measured from the readings (0 here), clamped to now
    assert max(got.t_mission_s) == 100.0


@pytest.mark.parametrize("offset", [0.0, 1_765_800_000.0, -50.0])
def test_clock_offset_is_measured_from_the_readings(offset):
    v = _unbound()
    got = v.check([Reading(1, offset + 10.0, 10, 10, 1.0), Reading(2, offset + 9.0, 10, 10, 1.0)], t_s=4.0)
    assert v.offset_s == pytest.approx(offset + 9.5 - 4.0)
    assert got.t_mission_s == [4.0, pytest.approx(3.5)]
    # a later batch: stamped on the same clock, it maps to the same mission times whatever the offset
    got = v.check([Reading(1, offset + 12.0, 10, 10, 1.0), Reading(3, offset + 30.0, 10, 10, 1.0)], t_s=6.0)
    assert got.t_mission_s == [6.0] and [r for _, r in got.rejected] == ["future"]
    assert v.clock_refused == {3}  # named: its own offset is 18 s from the median


def test_clock_offset_survives_a_delayed_first_batch_and_a_lying_sensor_in_small_batches():
    """The one clock rule: a first batch that waited 5 s (a busy loop) does not make the prompt
    readings after it 'future', and a sensor 100 s ahead, heard alone in its own batches (a
    line stream drained every tick), cannot drag the offset: it is refused, the others keep
    their mission times; the sensors whose own offset disagreed with the median are named."""
    o = 1_765_800_000.0
    v = _unbound()
    v.check([Reading(s, o + 10.0, 10.0 * s, 10, 1.0) for s in (1, 2, 3)], t_s=15.0)  # 5 s late
    times, refused = [], []
    for k in range(1, 30):  # one reading per batch, received 0.1 s after it was taken
        t = 10.0 + k
        got = v.check([Reading(1 + k % 3, o + t, 10.0 * (1 + k % 3), 10, 1.0)], t_s=t + 0.1)
        times += got.t_mission_s
        if k % 4 == 0:
            got = v.check([Reading(9, o + t + 100.0, 50.0, 20, 1.0)], t_s=t + 0.1)
            refused += [why for _, why in got.rejected]
            assert not got.accepted
    assert v.offset_s == pytest.approx(o - 0.1)
    # the offset is the least-delayed figure (0.1 s latency taken as part of the clock): every
    # prompt reading is accepted and maps to the mission time it was received at, but the first,
    # refused as 'future' while 2 of the 3 sensors' bounds still carried the 5 s delay
    assert len(times) == 28
    assert times[-20:] == pytest.approx([10.0 + k + 0.1 for k in range(10, 30)], abs=1e-6)
    assert refused == ["future"] * 7 and v.clock_refused == {2, 9}


def test_the_estimator_counts_and_survives_garbage():
    m = _mission()
    est = Estimator(m)
    est.validator = _unbound(m)
    est.update(2.0, [Reading(1, 2.0, 20.0, 20.0, 1.0), *[bad for _, bad in BAD], None, 3.5])
    assert est.counts["accepted"] == len(est.last.accepted) >= 1
    assert sum(est.counts.values()) == len(BAD) + 3  # every item accounted for
    assert est.counts["non-finite"] >= 6 and (est.mean >= 0).all() and est.amount() > 0


def test_a_reading_batch_gets_the_same_verdicts_as_its_readings():
    """The array fast path (ReadingBatch) and the per-reading path agree, reason by reason."""
    from cropduster.sensors import ReadingBatch

    ids = (1, 2, 3, 4, 2, 5, 1)
    pos = np.array([[10, 10], [20, 10], [150, 10], [30, 10], [20, 10], [40, 10], [50, 10]], dtype=float)
    val = np.array([1.0, math.nan, 1.0, -1.0, 2.0, 0.5, 1.0])
    a, b = _unbound(), _unbound()
    for t in (100.0, 102.0):
        got_a = a.check(ReadingBatch(t, ids, pos, val), t_s=t)
        got_b = b.check(
            [_raw(s, t, x, y, v) for s, (x, y), v in zip(ids, pos.tolist(), val, strict=True)], t_s=t
        )
        assert [r for _, r in got_a.rejected] == [r for _, r in got_b.rejected]
        assert got_a.t_mission_s == got_b.t_mission_s
        np.testing.assert_array_equal(got_a.positions_m, got_b.positions_m)
        assert got_a.accepted == got_b.accepted
    assert a.counts == b.counts
    assert a.counts["negative"] == 2 and a.counts["outside"] == 2 and a.counts["non-finite"] == 2
    assert a.counts["duplicate"] == 2 and a.counts["accepted"] == 6


def test_readings_at_their_own_times_as_arrays_get_the_verdicts_of_the_readings():
    """A batch whose readings carry their own times (the service's form on the mission clock)
    is validated as arrays with the verdicts of the same readings one by one, and iterates as
    those readings."""
    from cropduster.sensors import ReadingBatch

    ids = (1, 2, 3, 1, 4)
    times = np.array([100.0, 100.5, 101.0, 100.0, 79.0])  # 1 again: duplicate; 4: stale
    pos = np.array([[10, 10], [20, 10], [30, 10], [10, 10], [40, 10]], dtype=float)
    val = np.array([1.0, 2.0, 0.5, 1.0, 0.2])
    batch = ReadingBatch(101.0, ids, pos, val, times)
    readings = [Reading(s, t, x, y, v) for s, t, (x, y), v in zip(ids, times, pos.tolist(), val, strict=True)]
    assert list(batch) == readings
    a, b = _unbound(), _unbound()
    got_a, got_b = a.check(batch, t_s=101.0), b.check(readings, t_s=101.0)
    assert [r for _, r in got_a.rejected] == [r for _, r in got_b.rejected] == ["duplicate", "stale"]
    assert got_a.t_mission_s == got_b.t_mission_s
    assert got_a.accepted == got_b.accepted
    on_clock = got_b.on_mission_clock()
    assert list(on_clock) == [
        Reading(r.sensor, t, r.x_m, r.y_m, r.value)
        for r, t in zip(got_b.accepted, got_b.t_mission_s, strict=True)
    ]
    np.testing.assert_array_equal(on_clock.times, got_b.t_mission_s)
    joined = ReadingBatch.joined([on_clock, on_clock])
    assert list(joined) == list(on_clock) * 2


def test_the_validator_counts_the_samples_that_never_arrived():
    """With count_gaps, a sensor heard again after k sensor periods missed k - 1 samples (every
    finite reading counts as heard, accepted or not); without, nothing is counted."""
    m = _mission()
    period = float(m.sensors.period_s)
    v, off = _unbound(m, count_gaps=True), _unbound(m)
    for val in (v, off):
        val.check([Reading(1, 100.0, 10.0, 10.0, 1.0), Reading(2, 100.0, 20.0, 10.0, 1.0)], 100.0)
        val.check([Reading(1, 100.0 + period, 10.0, 10.0, 1.0)], 100.0 + period)  # no gap
        val.check(
            [
                Reading(1, 100.0 + 4 * period, 10.0, 10.0, 1.0),  # 2 missed
                Reading(2, 100.0 + 3 * period, 20.0, 10.0, -1.0),
            ],
            100.0 + 4 * period,
        )  # 2
    assert v.missed == 4 and off.missed == 0
    assert v.counts["negative"] == 1  # the refused reading was heard all the same


@pytest.mark.parametrize("as_batch", [True, False])
def test_a_network_sample_sent_again_or_older_is_refused_sensor_by_sensor(as_batch):
    """Each sensor against its own last accepted reading: the same sample again is a
    duplicate, an older one out-of-order, a newer one accepted (one reading per sensor)."""
    from cropduster.sensors import ReadingBatch

    ids, pos = (1, 2, 3), np.array([[10.0, 10.0], [20.0, 10.0], [30.0, 10.0]])
    v = _unbound()

    def check(t, values=(1.0, 1.0, 1.0)):
        batch = ReadingBatch(t, ids, pos, np.array(values))
        return v.check(batch if as_batch else list(batch), t_s=100.0)

    assert len(check(100.0).accepted) == 3
    assert [why for _, why in check(100.0).rejected] == ["duplicate"] * 3
    assert [why for _, why in check(99.0, (1.0, -1.0, 1.0)).rejected] == ["out-of-order"] * 3
    got = check(100.5, (1.0, -1.0, 1.0))  # sensor 2's negative reading leaves its last at 100
    assert [r.sensor for r in got.accepted] == [1, 3] and [w for _, w in got.rejected] == ["negative"]
    assert [r.sensor for r in check(100.2).accepted] == [2]
    assert v.counts == {"accepted": 6, "duplicate": 3, "out-of-order": 3 + 2, "negative": 1}


# ---------------------------------------------------------------------------- sensors.max_value
def test_a_reading_above_sensors_max_value_is_refused_with_its_numbers_and_counted():
    v = _unbound(_mission_with_max(5.0))
    got = v.check(
        [
            Reading(1, 100.0, 10.0, 10.0, 4.0),
            Reading(2, 100.0, 20.0, 10.0, 5.0),
            Reading(3, 100.0, 30.0, 10.0, 5.01),
            Reading(4, 100.0, 40.0, 10.0, 1e6),
        ],
        t_s=100.0,
    )
    assert [r.sensor for r in got.accepted] == [1, 2]  # at the bound is believable
    assert [(r.sensor, why) for r, why in got.rejected] == [
        (3, "too-large: reading.value = 5.01 > sensors.max_value = 5"),
        (4, "too-large: reading.value = 1000000.0 > sensors.max_value = 5"),
    ]
    assert v.counts == {"accepted": 2, "too-large": 2}
    # a repeat of a refused reading is refused for its value again (it was never accepted)
    again = v.check([Reading(4, 100.0, 40.0, 10.0, 1e6), Reading(1, 100.0, 10.0, 10.0, 9.0)], t_s=100.0)
    assert [why.split(":")[0] for _, why in again.rejected] == ["too-large", "duplicate"]
    # without the key nothing is too large
    assert not _unbound().check([Reading(4, 100.0, 40.0, 10.0, 1e6)], 100.0).rejected


def _mission_with_max(bound: float):
    return case(
        scale=100.0,
        ts=100.0,
        width=1.0,
        height=0.5,
        period=0.02,
        noise=NOISE,
        nx=20,
        mesh=4,
        overrides=(f"sensors.max_value={bound!r}",),
    )


def test_the_estimator_never_sees_a_reading_over_the_bound():
    """A lying sensor (1e6) beside honest ones: the estimate is exactly the one the honest
    readings alone give, and the liar is counted."""
    m = _mission_with_max(50.0)
    honest = [Reading(k, 2.0, 10.0 + 20 * k, 25.0, 0.5 + 0.1 * k) for k in range(4)]
    a, b = Estimator(m), Estimator(m)
    a.validator, b.validator = _unbound(m), _unbound(m)
    a.update(2.0, [*honest, Reading(9, 2.0, 50.0, 30.0, 1e6)])
    b.update(2.0, honest)
    np.testing.assert_array_equal(a.mean, b.mean)
    assert a.counts["too-large"] == 1 and a.counts["accepted"] == b.counts["accepted"] == 4


@pytest.mark.parametrize(
    "value, reason",
    [
        ("-1.0", "must be > 0"),
        ("0", "must be > 0"),
        ("nan", "must be finite"),
        ("inf", "must be finite"),
        ('"big"', "must be a number"),
        ("true", "must be a number"),
        ("0.3", "must be > 3 x sensors.noise_std = 0.3"),
    ],
)
def test_a_bad_sensors_max_value_is_a_config_error_naming_the_key(value, reason):
    with pytest.raises(ConfigError) as exc:
        case(noise=NOISE, overrides=(f"sensors.max_value={value}",))
    assert str(exc.value).startswith("sensors.max_value = ") and reason in str(exc.value)
    assert "\n" not in str(exc.value)


def test_the_mission_loader_reads_sensors_max_value_and_the_service_logs_the_refusal(tmp_path):
    """From the mission file to readings.csv: the key read as written, a reading over it
    refused with its numbers in the reason column, counted in the service's tally."""
    path = write_mission(tmp_path)
    path.write_text(path.read_text().replace("[sensors]\n", "[sensors]\nmax_value = 40\n"))
    mission = load_mission(path)
    assert mission.sensors.max_value == 40.0
    (tmp_path / "plain").mkdir()
    assert load_mission(write_mission(tmp_path / "plain")).sensors.max_value is None
    svc = Service(ServiceConfig(mission=mission, vehicles=("a", "b", "c", "d"), out=tmp_path / "run"))
    xy = mission.sensors.positions_m
    for k, value in enumerate((0.5, 40.0, 40.5, 1e6)):
        svc.queue.put_data(encode(Reading(k, 1.0, *map(float, xy[k]), value)))
    got = svc.ingest(1.0)
    svc.run.close()
    assert [r.value for r in got] == [0.5, 40.0]
    rows = readings_rows(tmp_path / "run")
    assert [(r["sensor"], r["value"], r["status"], r["reason"]) for r in rows] == [
        ("0", "0.5", "accepted", ""),
        ("1", "40.0", "accepted", ""),
        ("2", "40.5", "rejected", "too-large: reading.value = 40.5 > sensors.max_value = 40"),
        ("3", "1000000.0", "rejected", "too-large: reading.value = 1000000.0 > sensors.max_value = 40"),
    ]
    assert svc.validator.counts == {"accepted": 2, "too-large": 2}
