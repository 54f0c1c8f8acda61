"""The clock rule against a gateway that reconnects and sends its backlog (docs/design.md, Sensor
clock offset): honest sensors on one clock are never refused as ``clock``; the backlog's readings
are accepted at the mission times they were taken, or ``stale`` once older than
``sensors.max_age_s``, and the network's offset is not dragged by their delay; and liars taking
turns, a minority each batch, still cannot move it."""

from __future__ import annotations

import numpy as np
import pytest

from cropduster.estimator.evaluation import square_mission as case
from cropduster.sensors import Reading, ReadingValidator
from cropduster.sensors.registry import SensorRegistry

# field 100 m x 50 m; sensors.period_s 2 s, so max_age_s 20 s and clock_tolerance_s 2 s
OFF = 689.0  # the sensor network's clock: mission clock + 689 s (the emulator's head start)
LATENCY = 0.3  # mission seconds from a prompt reading's sample to its arrival
N = 40
XY = np.array([[5.0 + 11.0 * (k % 8), 5.0 + 9.0 * (k // 8)] for k in range(N)])


def _validator() -> ReadingValidator:
    """A validator of N static sensors registered at XY."""
    m = case(scale=100.0, ts=100.0, width=1.0, height=0.5, period=0.02, noise=0.1, nx=20, mesh=4)
    return ReadingValidator(m, registry=SensorRegistry.from_positions(XY, 1.0))


def _sample(t: float, ids: range | list[int] = range(N)) -> list[Reading]:
    """Every sensor in `ids` sampled at sensor-clock time t."""
    return [Reading(k, t, float(XY[k, 0]), float(XY[k, 1]), 1.0) for k in ids]


def _prompt(v: ReadingValidator, times: np.ndarray) -> None:
    """Whole sensor periods delivered promptly, one batch each; all accepted."""
    for t in times.tolist():
        got = v.check(_sample(t), t_s=t - OFF + LATENCY)
        assert len(got) == N and not got.rejected, got.rejected[:3]


def test_a_backlog_cut_mid_period_is_accepted_not_refused_as_clock():
    """The gateway drops while the offset is still settling and, reconnected, sends what it held
    in one burst that a tick drains mid-period: the first 15 sensors have one sample more in the
    batch than the rest (the emulator's period there 2.5 s, wider than the tolerance). Their own
    offsets are then 2.5 s ahead of the rest's latest bounds; both are delays on the way, the
    readings are all accepted at the mission times they were taken."""
    v = _validator()
    _prompt(v, np.arange(690.0, 696.0, 2.0))
    assert v.offset_s == pytest.approx(OFF - LATENCY)
    burst = [*_sample(696.0), *_sample(698.0), *_sample(700.5, range(15))]
    t_s = 700.5 - OFF + 2.35  # the newest in the burst waited 2.35 s
    got = v.check(burst, t_s=t_s)
    assert not got.rejected and not v.clock_refused
    np.testing.assert_allclose(got.t_mission_s, [r.t - (OFF - LATENCY) for r in burst])
    got = v.check([*_sample(700.5, range(15, N)), *_sample(702.5)], t_s=702.5 - OFF + LATENCY)
    assert len(got) == N + N - 15 and not got.rejected and v.counts["clock"] == 0


def test_a_backlog_after_a_long_drop_is_stale_or_accepted_and_the_offset_stays():
    """Settled, the gateway is away 50 s (more than two windows of max_age_s) and sends its
    backlog oldest first over two ticks, cut mid-period: the readings older than max_age_s
    behind the newest are ``stale``, every other one is accepted; the network's offset is not
    moved by the backlog's delay, so the prompt readings after it are all accepted too."""
    v = _validator()
    _prompt(v, np.arange(690.0, 760.0, 2.0))  # settled (the window ends 20 s after the first)
    offset = v.offset_s
    assert offset == pytest.approx(OFF - LATENCY) and not v.clock.settling(760.0 - OFF)
    held = np.arange(760.0, 810.0, 2.0)  # sampled while the gateway was away
    first = [r for t in held[:15].tolist() for r in _sample(t)] + _sample(float(held[15]), range(10))
    rest = _sample(float(held[15]), range(10, N)) + [r for t in held[16:].tolist() for r in _sample(t)]
    for batch, t_s in ((first, 810.0 - OFF + 0.5), (rest, 810.0 - OFF + 0.9)):
        got = v.check(batch, t_s=t_s)
        newest = max(r.t for r in batch)
        old = [r for r in batch if r.t < newest - v.max_age_s]
        assert got.rejected == [(r, "stale") for r in old]  # the first batch: its oldest 10 s
        assert got.accepted == [r for r in batch if r.t >= newest - v.max_age_s]
        np.testing.assert_allclose(got.t_mission_s, [r.t - offset for r in got.accepted])
    assert v.counts["stale"] == 5 * N and not v.clock_refused
    assert v.offset_s == pytest.approx(offset)
    _prompt(v, np.arange(810.0, 850.0, 2.0))
    assert v.offset_s == pytest.approx(offset) and v.counts["clock"] == v.counts["future"] == 0


def test_liars_taking_turns_cannot_move_the_offset():
    """A third of the ids at a time stamped 1000 s ahead, another third each period (so that
    every id lies within a window): each id's own offset is that of its latest batch, so the
    median stays the honest one, settling or settled; every lie is refused and its id named, and
    every id not lying in a batch is accepted in it."""
    v = _validator()
    _prompt(v, np.arange(690.0, 694.0, 2.0))
    for k, t in enumerate(np.arange(694.0, 780.0, 2.0).tolist()):
        liars = range(k % 3, N, 3)
        lies = [Reading(i, t + 1000.0, float(XY[i, 0]), float(XY[i, 1]), 1.0) for i in liars]
        got = v.check([*_sample(t), *lies], t_s=t - OFF + LATENCY)
        assert v.offset_s == pytest.approx(OFF - LATENCY), t
        why = {r: w for r, w in got.rejected}
        assert all(why.get(r) == "future" for r in lies)  # a lie, whatever the window
        honest = [r for r in _sample(t) if r.sensor % 3 != k % 3]
        assert set(honest) <= set(got.accepted)  # the ids not lying now: all accepted
        assert len(got) + len(got.rejected) == N + len(lies)
        assert {w for r, w in got.rejected if r not in lies} <= {"clock"}  # a liar's own sample
    assert v.clock_refused == set(range(N))


def test_a_first_batch_the_kernel_kept_the_oldest_of_is_accepted_its_fresh_one_future():
    """The planner's first batch: the gateway's socket buffer kept the oldest 4 s of what the
    emulator sent since its start and dropped the rest, then the first fresh sample (sensor 0's,
    126 s later) came in. Before any offset is known that one looks early (``future``); the old
    samples, sensor 0's too, are accepted (not ``clock``: the first batch makes the median it
    would be judged by), and the next batch (the rest of the fresh samples) raises the offset."""
    v = _validator()
    old = [*_sample(0.0), *_sample(2.0), *_sample(4.0, range(10))]
    fresh = _sample(126.0, [0])
    t_s = 126.0 - OFF + LATENCY
    got = v.check([*old, *fresh], t_s=t_s)
    assert got.rejected == [(fresh[0], "future")] and got.accepted == old
    got = v.check(_sample(126.0, range(1, N)), t_s=t_s + 0.1)
    assert len(got) == N - 1 and not got.rejected and v.counts["clock"] == 0
    assert v.offset_s == pytest.approx(OFF - LATENCY - 0.1)


def test_a_backlog_drained_over_batches_with_fresh_samples_is_no_clock_while_settling():
    """The planner's first batches: a gateway that held 4 s of what the emulator sent since its
    start drains it over three ticks, the third cut mid-period with sensors 6-11's last held
    sample beside the first fresh ones of sensors 0-11, 104 s later (a minority; as a CI run of
    test_service.py's TCP-gateway flight measured). Those fresh ones look early while the
    offset settles (``future``); every held sample is accepted, none refused as ``clock`` and
    no sensor named but those whose fresh samples were early; the fresh rest raises the offset."""
    v = _validator()
    held = [*_sample(0.0), *_sample(2.0), *_sample(4.0)]
    fresh = _sample(108.0, range(12))
    batches = ((held[: N + 5], 0.5), (held[N + 5 : 2 * N + 6], 0.97), ([*held[2 * N + 6 :], *fresh], 1.49))
    for batch, t_s in batches:
        got = v.check(batch, t_s=t_s)
        assert got.rejected == [(r, "future") for r in batch if r.t == 108.0], got.rejected[:3]
    assert v.counts["accepted"] == 3 * N and v.counts["clock"] == 0
    assert v.clock_refused == set(range(12))
    got = v.check(_sample(108.0, range(12, N)), t_s=1.76)
    assert not got.rejected and v.offset_s == pytest.approx(108.0 - 1.76)


def test_a_batch_cut_mid_period_is_no_clock_while_the_offset_settles():
    """After a first batch that waited 5 s, the next holds every sensor's sample at 690 s and,
    cut mid-period, 15 sensors' next at 692.5 s (the emulator's period there 2.5 s): those 15
    are a period ahead of the median that raises the offset, as a cut leaves honest sensors, not
    a clock. Their newest look early while the offset settles (``future``), the rest is
    accepted."""
    v = _validator()
    assert not v.check(_sample(688.0), t_s=688.0 - OFF + 5.0).rejected
    batch = [*_sample(690.0), *_sample(692.5, range(15))]
    got = v.check(batch, t_s=692.5 - OFF + LATENCY)
    assert v.offset_s == pytest.approx(690.0 - (692.5 - OFF + LATENCY))
    assert got.rejected == [(r, "future") for r in batch[N:]] and got.accepted == batch[:N]
    assert v.counts["clock"] == 0 and v.clock_refused == set(range(15))


def test_after_a_long_stall_the_offset_returns_at_once_and_no_fresh_reading_is_future():
    """Settled, the readings arrive 8 s late for 100 s (five windows: a stalled gateway, or a
    starved planner reading its socket late): the offset walks down after them, a step a
    minute. When the delay ends the network's median is back at the level the offset held, which
    no delay can raise a bound to: the offset returns to it in that batch, and every prompt
    reading after the stall is accepted at the mission time it was taken (a TCP-gateway flight on
    a loaded machine measured 1867 honest readings refused as ``future`` for 33 s of mission
    time while the offset climbed back a step a minute)."""
    v = _validator()
    _prompt(v, np.arange(690.0, 760.0, 2.0))
    settled = v.offset_s
    assert settled == pytest.approx(OFF - LATENCY)
    delay = 8.0
    for t in np.arange(760.0, 860.0, 2.0).tolist():
        got = v.check(_sample(t), t_s=t - OFF + LATENCY + delay)
        assert len(got) == N and not got.rejected, got.rejected[:3]
    lowered = v.offset_s
    assert settled - lowered > 1.0  # it followed the delay down (the step a minute allows ~3.3 s)
    t0 = 860.0
    got = v.check(_sample(t0), t_s=t0 - OFF + LATENCY)
    assert len(got) == N and not got.rejected, got.rejected[:3]
    assert v.offset_s == pytest.approx(settled)
    np.testing.assert_allclose(got.t_mission_s, [t0 - settled] * N)
    _prompt(v, np.arange(862.0, 900.0, 2.0))
    assert v.counts["future"] == 0 and v.counts["clock"] == 0


def test_beyond_the_highest_offset_held_a_network_still_moves_it_a_step_a_minute():
    """The free return stops at the highest offset held: a whole network 30 s ahead of it (a
    clock that jumped, or every key stolen) still moves the offset only a step a minute, and its
    readings beyond the tolerance are ``future``."""
    v = _validator()
    _prompt(v, np.arange(690.0, 760.0, 2.0))
    settled = v.offset_s
    for t in np.arange(760.0, 820.0, 2.0).tolist():  # one minute of a network 30 s ahead
        got = v.check(_sample(t + 30.0), t_s=t - OFF + LATENCY)
        assert {why for _, why in got.rejected} <= {"future"}
    assert v.offset_s - settled <= 2.0 * 2.0 + 1e-9  # the bucket's step and a minute's worth
    assert v.counts["future"] > 20 * N
