"""A nonlinear pump, end to end: the link sends the PWM the mission's flow calibration gives the
wanted flow, the emulated pump flows by the same table, and the record read from the link's
tlog agrees with what the emulator's tank and its world's spray log say flowed.

Truth is the emulator: its tank's litres over its own clock and its world's sprays.csv (the
flowing share of full flow at every model step)."""

from __future__ import annotations

import asyncio
import csv
import math

import numpy as np
import pytest

from cropduster.config import load_mission
from cropduster.errors import LinkError
from cropduster.link.ardupilot import ArduPilotLink
from cropduster.link.ardupilot_params import pump_range
from cropduster.link.connect import open_vehicle
from cropduster.link.vehicle import LinkConfig, Setpoint
from cropduster.record.calibration import FlowCalibration
from cropduster.record.job import job_from_mission
from cropduster.record.record import make_record
from cropduster_sim.emulator import EmulatorConfig, EmulatorThread
from cropduster_sim.testing import spray_drone
from cropduster_sim.world import emulator_config_for, world_factory
from tests.job_helpers import DEMO

# a pump that barely moves at first and saturates at the top: nothing like linear in PWM
PAIRS = [[1000, 0.0], [1150, 0.4], [1400, 2.0], [1700, 4.6], [2000, 6.0]]
LEVELS = (0.15, 0.4, 0.7, 0.8)  # shares of the highest flow (6 L/min) the planner asks for
SPEEDUP = 10.0
HOLD_S = 12.0  # vehicle seconds at each level


def test_the_table_is_far_from_the_linear_pwm_so_the_checks_below_can_fail():
    cal = FlowCalibration.from_pairs(PAIRS)
    for level in LEVELS:
        linear_pwm = 1000 + 1000 * level  # what a link without the table sends
        got = float(cal.flow_l_min(linear_pwm))
        assert abs(got / (level * 6.0) - 1) > 0.05, level


def test_round_trip_pwm_to_flow_to_the_links_pwm_within_one_microsecond():
    cal = FlowCalibration.from_pairs(PAIRS)
    link = ArduPilotLink(LinkConfig("tcp:127.0.0.1:1", pump_calibration=cal))
    link._pwm_range = (1000, 2000)  # noqa: SLF001 (what prepare() reads from SERVO9_MIN/MAX)
    for pwm in range(1000, 2001):
        level = float(cal.flow_l_min(pwm)) / cal.max_l_min
        assert abs(link.pump_pwm(level) - pwm) <= 1, pwm
    assert link.pump_pwm(0.0) == 1000  # off is SERVO9_MIN
    plain = ArduPilotLink(LinkConfig("tcp:127.0.0.1:1"))
    plain._pwm_range = (1000, 2000)  # noqa: SLF001
    assert plain.pump_pwm(0.25) == 1250  # without a table: linear in SERVOn_MIN..MAX


class _Params:
    """What pump_range reads of a link: SERVO9_MIN/MAX and the configuration."""

    def __init__(self, cal: FlowCalibration, lo: float = 1000.0, hi: float = 2000.0) -> None:
        self.cfg = LinkConfig("tcp:127.0.0.1:1", pump_calibration=cal)
        self.target_system = 1
        self.values = {"SERVO9_MIN": lo, "SERVO9_MAX": hi}

    async def get_param(self, name: str) -> float:
        return self.values[name]

    async def set_param(self, name: str, value: float) -> None:
        self.values[name] = value

    def event(self, text: str) -> None:
        pass


@pytest.mark.parametrize(
    "pairs, lo, hi, words",
    [
        ([[900, 0.0], [1000, 0.5], [2000, 6.0]], 1000, 2000, "SERVO9_MIN = 1000 us gives 0.5 L/min"),
        ([[1000, 0.0], [2100, 6.0]], 1000, 2000, "SERVO9_MAX = 2000 us is below"),
    ],
)
def test_a_table_the_output_cannot_follow_is_refused_at_prepare(pairs, lo, hi, words):
    peer = _Params(FlowCalibration.from_pairs(pairs), lo, hi)
    with pytest.raises(LinkError, match=words) as e:
        asyncio.run(pump_range(peer, 9))
    assert "\n" not in str(e.value)
    assert asyncio.run(pump_range(_Params(FlowCalibration.from_pairs(PAIRS)), 9)) == (1000, 2000)


def _spray_log_litres(path, sysid: int, dt_s: float, max_l_min: float, max_rate: float) -> float:
    """Litres the world's spray log says flowed from drone `sysid` (rate over each model step)."""
    with open(path, newline="") as fh:
        rows = [r for r in csv.DictReader(fh) if int(r["sysid"]) == sysid]
    return sum(float(r["rate_model"]) / max_rate * max_l_min / 60.0 * dt_s for r in rows)


def test_a_nonlinear_pump_flows_what_the_link_asks_and_the_record_agrees(tmp_path):
    mission = load_mission(DEMO, (f"vehicles.flow_calibration={PAIRS}",))
    cal = mission.sprayer.flow_calibration
    assert cal is not None and cal.pwm_us == tuple(float(p) for p, _ in PAIRS)
    emu_dir, run = tmp_path / "emulator", tmp_path / "run"
    run.mkdir()
    cfg = emulator_config_for(
        mission,
        EmulatorConfig(base_port=0, speedup=SPEEDUP, boot_s=3.0, params=spray_drone(), log_dir=emu_dir),
    )
    th = EmulatorThread(cfg, world_factory(mission, log_dir=emu_dir))
    th.start()
    v = th.vehicles[0]
    flows: list[tuple[float, float, int]] = []

    async def fly() -> None:
        link = await open_vehicle(
            LinkConfig(
                f"tcp:127.0.0.1:{th.addresses[0][1]}",
                origin=mission.field.origin,
                speedup=SPEEDUP,
                pump_calibration=cal,
                tlog=run / "vehicle-{sysid}.tlog",
            )
        )
        try:
            await link.prepare()
            await link.arm_and_takeoff(4.0)
            link.set_target(Setpoint(60.0, 60.0, 4.0, 0.0, 0.0, 0.0))
            for level in LEVELS:
                await link.set_spray(level)
                t0, l0 = v.t, v.sprayed_l
                await asyncio.sleep(HOLD_S / SPEEDUP)
                t1, l1 = v.t, v.sprayed_l
                flows.append((level, (l1 - l0) / (t1 - t0) * 60.0, int(v.servo[9])))
            await link.set_spray(0.0)
            await asyncio.sleep(2.0 / SPEEDUP)  # the pump's off report reaches the tlog
            await link.finish("land")
            await link.wait_state(lambda: not link.state.armed, 120, "landed and disarmed")
        finally:
            await link.close()

    try:
        asyncio.run(fly())
        sprayed = v.sprayed_l
    finally:
        th.stop()
    for level, l_min, pwm in flows:
        # the link sent the table's PWM for the flow, and the emulated pump gave that flow
        assert abs(pwm - cal.pwm_for(level * cal.max_l_min)) <= 1.0, (level, pwm)
        assert l_min == pytest.approx(level * cal.max_l_min, rel=0.02), (level, l_min)
    rec = make_record(run, job_from_mission(mission))
    dt_s = mission.model.dt * mission.field.time_scale_s
    logged = _spray_log_litres(
        emu_dir / "sprays.csv", 1, dt_s, cal.max_l_min, float(mission.vehicles.spray_max_rate)
    )
    asked = sum(level * cal.max_l_min / 60.0 * HOLD_S for level in LEVELS)
    assert sprayed > 0.8 * asked and math.isfinite(rec["total_l"])
    assert rec["total_l"] == pytest.approx(sprayed, rel=0.02)
    assert rec["total_l"] == pytest.approx(logged, rel=0.02)
    assert np.isclose(logged, sprayed, rtol=0.02)
