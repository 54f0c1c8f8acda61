"""What the record takes from a mission: defaults for the keys today's missions do not have, and
the values where a mission has them (as attributes or as tables)."""

from __future__ import annotations

import hashlib
from pathlib import Path
from types import SimpleNamespace

import pytest

from cropduster.config import load_mission
from cropduster.errors import ConfigError
from cropduster.record.calibration import FlowCalibration
from cropduster.record.job import OperatorInfo, ProductInfo, job_from_mission
from tests.job_helpers import model_units_demo

DEMO = Path(__file__).resolve().parents[2] / "missions" / "demo-field.toml"


@pytest.fixture(scope="module")
def demo():
    return model_units_demo()


def test_todays_mission_gives_the_defaults(demo):
    """A mission in model units (no [product], no sprayer keys): the record's defaults."""
    job = job_from_mission(demo)
    assert job.product == ProductInfo() and job.operator == OperatorInfo() and job.tank_l is None
    assert job.flow.calibration is None and job.flow.unit == "model amount"
    assert (job.flow.pwm_off, job.flow.pwm_full) == (demo.plan.pwm_off, demo.plan.pwm_full)
    assert job.flow.spray_max_rate == demo.vehicles.spray_max_rate
    assert job.flow.time_scale_s == demo.field.time_scale_s
    assert job.swath_m == 2 * demo.vehicles.footprint_radius_m
    assert job.pump_servo == demo.vehicles.pump_servo
    assert job.origin == demo.field.origin and job.no_spray == tuple(demo.field.no_spray)
    assert job.field_name == "demo-field"
    assert job.field_area_ha == pytest.approx(demo.field.polygon.area / 1e4)
    assert job.mission_sha256 == hashlib.sha256(demo.to_toml().encode()).hexdigest()  # no file


def test_the_bundled_demo_is_a_job_in_litres():
    """missions/demo-field.toml's [product], [operator] and sprayer keys reach the record."""
    job = job_from_mission(load_mission(DEMO))
    assert job.product == ProductInfo(
        "Demo insecticide 2.5 EC (tank mix)", "EPA Reg. No. 00000-0 (demo)", 400.0
    )
    assert job.operator.name == "Demo Applicator" and job.tank_l == 20.0 and job.swath_m == 20.0
    assert job.field_name == "North 40, soybean block 3" and job.flow.unit == "L"
    assert float(job.flow.per_second(1500)) == pytest.approx(3.0 / 60)
    assert job.mission_sha256 == hashlib.sha256(DEMO.read_bytes()).hexdigest()


def with_keys(demo, vehicles: dict, **tables):
    """The demo mission as it reads once the new keys exist (attributes beside the old ones)."""
    v = SimpleNamespace(
        **{k: getattr(demo.vehicles, k) for k in ("footprint_radius_m", "spray_max_rate", "pump_servo")},
        **vehicles,
    )
    return SimpleNamespace(
        name=demo.name,
        path=demo.path,
        field=demo.field,
        plan=demo.plan,
        vehicles=v,
        to_toml=demo.to_toml,
        **tables,
    )


def test_the_new_keys_are_read_where_the_mission_has_them(demo):
    cal = [[1100, 0], [1500, 2.0], [1900, 4.4]]
    m = with_keys(
        demo,
        {"tank_l": 20.0, "swath_m": 8.0, "flow_calibration": cal},
        product={"name": "Karate Zeon", "registration": "EPA 100-1097", "rate_l_ha": 15},
        operator=SimpleNamespace(name="A. Pilot", certificate="IA-12345"),
    )
    job = job_from_mission(m)
    assert job.product == ProductInfo("Karate Zeon", "EPA 100-1097", 15.0)
    assert job.operator == OperatorInfo("A. Pilot", "IA-12345")
    assert job.tank_l == 20.0 and job.swath_m == 8.0
    assert job.flow.calibration == FlowCalibration((1100.0, 1500.0, 1900.0), (0.0, 2.0, 4.4))
    assert job.flow.unit == "L" and float(job.flow.per_second(1500)) == pytest.approx(2.0 / 60)


def test_a_calibration_already_checked_is_taken_as_it_is(demo):
    cal = FlowCalibration((1000.0, 2000.0), (0.0, 3.0))
    assert job_from_mission(with_keys(demo, {"flow_calibration": cal})).flow.calibration is cal


def test_a_bad_calibration_in_a_mission_is_named(demo):
    m = with_keys(demo, {"flow_calibration": [[1100, 0], [1500, 2.0], [1400, 3.0]]})
    with pytest.raises(ConfigError, match=r"^vehicles.flow_calibration\[2\] = \[1400, 3\]: not monotone"):
        job_from_mission(m)


def test_a_field_without_an_origin_is_refused_unless_one_is_given(demo):
    m = with_keys(demo, {})
    m.field = SimpleNamespace(
        **{k: getattr(demo.field, k) for k in ("polygon", "no_spray", "time_scale_s")}, origin=None
    )
    with pytest.raises(ConfigError, match="field.origin"):
        job_from_mission(m)
    assert job_from_mission(m, origin=demo.field.origin).origin == demo.field.origin
