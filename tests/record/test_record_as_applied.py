"""The as-applied map against independent truths: a straight pass at known speed and flow reads
the analytic rate, L/ha = flow / (speed x swath) x 10^4 / 60; every litre pumped is on the map;
litres outside the field and in no-spray zones are the swept area's share; the log is read on
the vehicle's clock, from the vehicle only, past garbage and a truncated end."""

from __future__ import annotations

import math

import numpy as np
import pytest
from shapely.geometry import box

from cropduster.geo import GeoOrigin
from cropduster.link.codec import mavlink as M
from cropduster.link.codec import new_mavlink
from cropduster.record.as_applied import build_as_applied, sorties
from cropduster.record.calibration import FlowCalibration
from cropduster.record.flightlog import DroneLog, read_drone_log
from cropduster.record.job import FlowModel, Job
from cropduster.record.synthetic import TrackSample, polyline_flight, straight_pass, write_vehicle_tlog

ORIGIN = GeoOrigin(41.98702, -93.63125, 300.0)
CAL = FlowCalibration((1100.0, 1500.0, 1900.0), (0.0, 2.0, 5.0))  # 1500 us: 2 L/min
SWATH = 12.0


def job(flow: FlowModel | None = None, no_spray=(), field=None) -> Job:
    return Job(
        "square",
        field or box(0, 0, 300, 300),
        ORIGIN,
        flow or FlowModel(CAL),
        SWATH,
        no_spray=tuple(no_spray),
    )


def flown(tmp_path, samples, sysid=1, **kw):
    path = write_vehicle_tlog(tmp_path / f"vehicle-{sysid}.tlog", sysid, ORIGIN, samples, **kw)
    return read_drone_log(path)


def pumped(samples, flow: FlowModel) -> float:
    """The litres the samples' pump PWMs give, held from each sample to the next (the truth)."""
    t = np.array([s.t_s for s in samples])
    q = flow.per_second(np.array([s.pwm for s in samples], dtype=float))
    return float((q[:-1] * np.diff(t)).sum())


@pytest.mark.parametrize("heading", [0.0, 30.0, 90.0, 135.0])
@pytest.mark.parametrize("speed", [3.0, 5.0])
def test_a_straight_pass_reads_the_analytic_rate(tmp_path, heading, speed):
    start, duration = (150.0, 150.0), 16.0
    log = flown(tmp_path, straight_pass(start, heading, speed, duration, 1500))
    a = build_as_applied([log], job())
    truth_l_ha = 2.0 / (speed * SWATH) * 1e4 / 60
    g = a.grid
    ny, nx = g.shape
    x, y = np.meshgrid(g.x0_m + (np.arange(nx) + 0.5) * g.cell_m, g.y0_m + (np.arange(ny) + 0.5) * g.cell_m)
    h = math.radians(heading)
    along = (x - start[0]) * math.sin(h) + (y - start[1]) * math.cos(h)
    across = (x - start[0]) * math.cos(h) - (y - start[1]) * math.sin(h)
    edge = math.sqrt(2) * g.cell_m / 2 + g.cell_m / 4  # a cell's half diagonal + the deposit's reach
    inner = (np.abs(across) < SWATH / 2 - edge) & (along > edge) & (along < speed * duration - edge)
    outer = (np.abs(across) > SWATH / 2 + edge) | (along < -edge) | (along > speed * duration + edge)
    assert inner.sum() > 50
    assert g.l_ha[inner] == pytest.approx(truth_l_ha, rel=0.01)
    assert np.all(g.l_ha[outer] == 0.0)
    assert a.total_l == pytest.approx(2.0 * duration / 60, rel=1e-12)
    assert a.drones[0].litres == a.total_l
    assert a.max_l_ha == pytest.approx(truth_l_ha, rel=0.01)
    assert a.treated_area_ha == pytest.approx(speed * duration * SWATH / 1e4, rel=1e-3)
    assert a.mean_l_ha == pytest.approx(truth_l_ha, rel=1e-3)
    assert a.outside_field_l == 0.0 and a.no_spray_l == 0.0


def lawnmower() -> list[TrackSample]:
    legs = [((20.0, 20.0), 1000)]
    for k in range(6):
        y = 20.0 + 12.0 * k
        east = k % 2 == 0
        legs += [((180.0 if east else 20.0, y), 1300 + 80 * k), ((180.0 if east else 20.0, y + 12.0), 1000)]
    return polyline_flight(legs, (20.0, 5.0), 4.0)


@pytest.mark.parametrize(
    "flow", [FlowModel(CAL), FlowModel(None, 1000, 2000, 4.0, 100.0)], ids=["calibrated", "model-units"]
)
def test_every_litre_pumped_is_on_the_map(tmp_path, flow):
    samples = lawnmower()
    a = build_as_applied([flown(tmp_path, samples)], job(flow))
    truth = pumped(samples, flow)
    assert truth > 0
    assert a.total_l == pytest.approx(truth, rel=1e-12)
    assert float(a.grid.litres.sum()) == pytest.approx(truth, rel=1e-12)
    assert a.unit == ("L" if flow.calibration else "model amount")


def test_model_units_are_the_pwm_fraction_times_the_mission_rate(tmp_path):
    flow = FlowModel(None, 1000, 2000, 4.0, 100.0)  # 4 per model time unit of 100 s
    log = flown(tmp_path, straight_pass((50, 50), 90, 5.0, 20.0, 1250))
    a = build_as_applied([log], job(flow))
    assert a.total_l == pytest.approx(0.25 * 4.0 / 100.0 * 20.0, rel=1e-12)
    assert "model units" in flow.source and a.unit == "model amount"


def test_litres_outside_the_field_are_the_swept_share_outside(tmp_path):
    field = box(0, 0, 100, 100)
    log = flown(tmp_path, straight_pass((60.0, 50.0), 90, 5.0, 16.0, 1500))  # x 60..140
    a = build_as_applied([log], job(field=field))
    assert a.outside_field_l == pytest.approx(a.total_l * 40 / 80, rel=1e-9)
    assert a.drones[0].outside_field_l == a.outside_field_l
    assert float(a.grid.litres.sum()) == pytest.approx(a.total_l, rel=1e-12)  # the map reaches it


def test_litres_in_no_spray_zones_are_the_swept_share_inside(tmp_path):
    zones = [box(40, 40, 60, 60), box(100, 44, 120, 47)]  # all the swath; 3 m of it
    log = flown(tmp_path, straight_pass((10.0, 50.0), 90, 5.0, 24.0, 1500))  # x 10..130, y 44..56
    a = build_as_applied([log], job(no_spray=zones))
    share = (20 / 120) + (20 / 120) * (3 / 12)
    assert a.no_spray_l == pytest.approx(a.total_l * share, rel=1e-9)
    assert a.outside_field_l == 0.0


def test_a_clean_flight_puts_nothing_outside_or_in_zones(tmp_path):
    zones = [box(100, 150, 140, 190)]
    a = build_as_applied([flown(tmp_path, lawnmower())], job(no_spray=zones))
    assert a.total_l > 0 and a.outside_field_l == 0.0 and a.no_spray_l == 0.0


def test_sorties_are_takeoff_to_landing_cycles(tmp_path):
    one = polyline_flight([((60.0, 20.0), 1500)], (20.0, 5.0), 4.0)
    end = one[-1].t_s + 30.0
    two = [TrackSample(s.t_s + end, s.east_m, s.north_m, s.up_m, s.ve_m_s, s.vn_m_s, s.pwm) for s in one]
    log = flown(tmp_path, one + two)
    assert sorties(log.rel_alt_m) == 2
    assert build_as_applied([log], job()).drones[0].sorties == 2
    assert sorties(np.array([4.0, 4.0, 0.2])) == 1  # a log that starts in the air
    assert sorties(np.array([0.0, 0.8, 0.6, 0.9, 0.0])) == 0  # hops under the takeoff height


def test_the_log_is_read_on_the_vehicles_clock(tmp_path):
    samples = straight_pass((50, 50), 90, 5.0, 20.0, 1500)
    real = build_as_applied([flown(tmp_path / "a", samples)], job())
    fast = build_as_applied([flown(tmp_path / "b", samples, speedup=10.0)], job())
    assert fast.total_l == pytest.approx(real.total_l, rel=1e-12)
    np.testing.assert_allclose(fast.grid.litres, real.grid.litres, rtol=0, atol=1e-15)
    d = fast.drones[0]
    assert d.spray_end_wall_s - d.spray_start_wall_s == pytest.approx(2.0, abs=1e-6)  # wall: 20 s / 10


def test_the_pump_clock_wrapping_at_32_bits_of_microseconds(tmp_path):
    samples = straight_pass((50, 50), 90, 5.0, 10.0, 1500, t0_s=4290.0)  # time_usec wraps at 4294.97 s
    a = build_as_applied([flown(tmp_path, samples)], job())
    assert a.total_l == pytest.approx(2.0 * 10.0 / 60, rel=1e-12)


def test_only_the_vehicles_own_frames_count_past_garbage_and_a_cut_end(tmp_path):
    samples = straight_pass((50, 50), 90, 5.0, 20.0, 1500)
    clean = build_as_applied([flown(tmp_path / "clean", samples)], job())
    first = write_vehicle_tlog(tmp_path / "a" / "vehicle-1.tlog", 1, ORIGIN, samples[:100]).read_bytes()
    second = write_vehicle_tlog(tmp_path / "b" / "vehicle-1.tlog", 1, ORIGIN, samples[100:]).read_bytes()
    gcs = new_mavlink(255, 190)
    gcs.send(M.MAVLink_global_position_int_message(5000, 0, 0, 0, 0, 0, 0, 0, 0))  # not the vehicle
    other = (1_798_000_005_000_000).to_bytes(8, "big") + gcs.file.take()
    path = tmp_path / "dirty" / "vehicle-1.tlog"
    path.parent.mkdir()
    path.write_bytes(first + other + b"\x00\x13garbage" + second + second[:20])  # a record cut short
    log = read_drone_log(path)
    assert log.truncated and log.skipped_bytes > 0
    dirty = build_as_applied([log], job())
    assert dirty.total_l == pytest.approx(clean.total_l, rel=1e-12)
    np.testing.assert_allclose(dirty.grid.litres, clean.grid.litres, rtol=0, atol=1e-15)


def test_a_bad_cell_size_is_refused():
    with pytest.raises(ValueError, match="cell_m = 0"):
        build_as_applied([], job(), cell_m=0)


def test_a_position_jump_is_not_swept_but_counted(tmp_path):
    samples = straight_pass((50, 50), 90, 5.0, 20.0, 1500)
    k = 100
    s = samples[k]
    samples[k] = TrackSample(s.t_s, s.east_m + 5000.0, s.north_m, s.up_m, s.ve_m_s, s.vn_m_s, s.pwm)
    a = build_as_applied([flown(tmp_path, samples)], job())  # one fix 5 km off
    assert a.grid.shape[1] * a.grid.cell_m < 400  # the map did not stretch to the glitch
    assert a.unplaced_l == pytest.approx(2.0 / 60 * 0.2, rel=1e-9)  # the two intervals around it
    assert a.total_l == pytest.approx(2.0 * 20.0 / 60, rel=1e-12)
    assert float(a.grid.litres.sum()) + a.unplaced_l == pytest.approx(a.total_l, rel=1e-12)


def test_no_fix_positions_are_left_out(tmp_path):
    samples = straight_pass((50, 50), 90, 5.0, 20.0, 1500)
    clean = build_as_applied([flown(tmp_path / "a", samples)], job())
    mav = new_mavlink(1, 1)
    path = write_vehicle_tlog(tmp_path / "b" / "vehicle-1.tlog", 1, ORIGIN, samples)
    mav.send(M.MAVLink_global_position_int_message(0, 0, 0, 0, 0, 0, 0, 0, 65535))  # before a fix
    path.write_bytes((1_797_999_999_000_000).to_bytes(8, "big") + mav.file.take() + path.read_bytes())
    log = read_drone_log(path)
    assert len(log.t_s) == len(samples)
    assert build_as_applied([log], job()).total_l == clean.total_l


def test_spray_far_beyond_the_field_is_off_the_map_and_outside(tmp_path):
    near = straight_pass((50, 50), 90, 5.0, 10.0, 1500)
    far = straight_pass((3000, 50), 90, 5.0, 10.0, 1500)
    a = build_as_applied([flown(tmp_path, near, sysid=1), flown(tmp_path, far, sysid=2)], job())
    assert a.grid.shape[1] * a.grid.cell_m < 300 + 2 * 1000 + 20
    stray = a.drones[1]
    assert stray.off_map_l == pytest.approx(stray.litres, rel=1e-12)
    assert stray.outside_field_l == pytest.approx(stray.litres, rel=1e-12)
    assert float(a.grid.litres.sum()) + a.off_map_l == pytest.approx(a.total_l, rel=1e-12)


def test_samples_in_the_field_frame_make_the_same_map_as_their_tlog(tmp_path):
    samples = straight_pass((50, 50), 30, 5.0, 20.0, 1500)
    from_tlog = build_as_applied([flown(tmp_path, samples)], job())
    t = np.array([s.t_s for s in samples])
    en = np.array([(s.east_m, s.north_m) for s in samples])
    log = DroneLog.from_local(1, ORIGIN, t, en, np.array([s.pwm for s in samples]))
    local = build_as_applied([log], job())
    assert local.total_l == pytest.approx(from_tlog.total_l, rel=1e-12)
    # the same map to the tlog's rounding (1e-7 degree, 1 cm/s: under 1 % of a cell, as the
    # analytic pass test finds)
    np.testing.assert_allclose(local.grid.litres, from_tlog.grid.litres, atol=1e-2 * local.grid.litres.max())


def test_a_reboot_mid_log_continues_the_vehicle_clock(tmp_path):
    first = write_vehicle_tlog(
        tmp_path / "a" / "vehicle-1.tlog", 1, ORIGIN, straight_pass((50, 50), 90, 5.0, 10.0, 1500)
    ).read_bytes()
    second = write_vehicle_tlog(
        tmp_path / "b" / "vehicle-1.tlog",
        1,
        ORIGIN,  # boot clock from 0 again
        straight_pass((50, 100), 90, 5.0, 10.0, 1500),
        wall0_s=1_798_000_060.0,
    )
    path = tmp_path / "vehicle-1.tlog"
    path.write_bytes(first + second.read_bytes())
    log = read_drone_log(path)
    assert np.all(np.diff(log.t_s) > 0) and log.t_s[-1] == pytest.approx(10.0 + 50.0 + 10.0, abs=0.2)
    a = build_as_applied([log], job())
    gap_s = log.t_s[log.t_s > 30][0] - log.t_s[log.t_s < 30][-1]  # the pump last reported on
    assert gap_s == pytest.approx(50.0, abs=0.2)
    assert a.unplaced_l == pytest.approx(2.0 * gap_s / 60, rel=1e-9)  # held, counted, not mapped
    assert a.total_l == pytest.approx(2 * 2.0 * 10.0 / 60 + a.unplaced_l, rel=1e-9)
    assert float(a.grid.litres.sum()) == pytest.approx(2 * 2.0 * 10.0 / 60, rel=1e-9)


def test_a_hover_sprays_along_the_boom_square_to_the_heading(tmp_path):
    t = np.arange(0.0, 10.01, 0.1)
    log = DroneLog.from_local(1, ORIGIN, t, np.tile([100.0, 100.0], (len(t), 1)), np.full(len(t), 1500))
    log.hdg_deg[:] = 90.0  # facing east: the boom lies north-south
    a = build_as_applied([log], job())
    assert a.total_l == pytest.approx(2.0 * 10.0 / 60, rel=1e-12)
    assert float(a.grid.litres.sum()) == pytest.approx(a.total_l, rel=1e-12)
    j, i = np.nonzero(a.grid.litres)
    g = a.grid
    xs, ys = g.x0_m + (i + 0.5) * g.cell_m, g.y0_m + (j + 0.5) * g.cell_m
    assert np.all(np.abs(xs - 100.0) <= g.cell_m) and np.ptp(ys) >= SWATH - 2 * g.cell_m
