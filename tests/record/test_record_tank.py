"""A tank holds what it holds: a pump output left on after the tank ran dry moves nothing, so
the record counts at most a tank per fill (full again after vehicles.refill_s on the ground)
and names the rest as pumped dry."""

from __future__ import annotations

import dataclasses

import pytest

from cropduster.config import load_mission
from cropduster.record.job import job_from_mission
from cropduster.record.record import make_record
from cropduster.record.synthetic import polyline_flight, write_vehicle_tlog
from tests.job_helpers import DEMO


def test_a_pump_left_on_with_the_tank_dry_is_not_litres(tmp_path):
    mission = load_mission(DEMO)
    job = dataclasses.replace(job_from_mission(mission), tank_l=2.0)
    # 1600 us is 3.6 L/min (the demo's calibration): 160 m at 5 m/s is 32 s, 1.92 L; two legs
    # pump 3.84 L, but the tank holds 2 L
    legs = [((20.0, 20.0), 1000), ((180.0, 20.0), 1600), ((180.0, 40.0), 1000), ((20.0, 40.0), 1600)]
    write_vehicle_tlog(
        tmp_path / "vehicle-1.tlog", 1, mission.field.origin, polyline_flight(legs, (20.0, 10.0), 5.0)
    )
    rec = make_record(tmp_path, job)
    assert rec["total_l"] == pytest.approx(2.0, rel=1e-6)
    assert rec["dry_pump_l"] == pytest.approx(2 * 3.6 * 32 / 60 - 2.0, rel=0.01)
    assert any("with the tank empty" in f for f in rec["findings"])
    # without a tank size every litre the pump was asked for counts
    rec = make_record(tmp_path, dataclasses.replace(job, tank_l=None), tmp_path / "no-tank")
    assert rec["total_l"] == pytest.approx(2 * 3.6 * 32 / 60, rel=0.01) and rec["dry_pump_l"] == 0.0
