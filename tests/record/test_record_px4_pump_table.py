"""A nonlinear pump on PX4: the PX4 link's DO_SET_ACTUATOR value puts the pump output at the PWM
the mission's flow calibration gives the wanted flow, the emulator's PX4 flavour's pump flows by
the same table, and the record read from the link's tlog agrees with the emulator's tank.

Truth is the emulator: its pump output's PWM, its tank's litres over its own clock."""

from __future__ import annotations

import asyncio

import pytest

from cropduster.config import load_mission
from cropduster.errors import LinkError
from cropduster.link.connect import open_vehicle
from cropduster.link.px4 import PWM_PUMP_US, Px4Link
from cropduster.link.vehicle import LinkConfig, Setpoint
from cropduster.record.calibration import FlowCalibration
from cropduster.record.job import job_from_mission
from cropduster.record.record import make_record
from cropduster_sim.emulator import EmulatorConfig, EmulatorThread
from cropduster_sim.world import emulator_config_for, world_factory
from tests.job_helpers import DEMO
from tests.record.test_record_pump_table import HOLD_S, LEVELS, PAIRS

PX4_SIM_OUTPUT = (("SERVO9_MIN", PWM_PUMP_US[0]), ("SERVO9_MAX", PWM_PUMP_US[1]))
SPEEDUP = 4.0  # MAVSDK re-sends offboard setpoints at 20 Hz wall (docs/autopilot-notes.md#mavsdk)


def test_the_actuator_value_lands_on_the_tables_pwm_within_one_microsecond():
    """The emulator's (and PX4's) output: PWM = lo + (value + 1) / 2 x (hi - lo), rounded."""
    cal = FlowCalibration.from_pairs(PAIRS)
    link = Px4Link(LinkConfig("tcp:127.0.0.1:1", pump_calibration=cal))
    lo, hi = PWM_PUMP_US
    for pwm in range(1000, 2001):
        level = float(cal.flow_l_min(pwm)) / cal.max_l_min
        out = round(lo + (link.actuator_value(level) + 1.0) / 2.0 * (hi - lo))
        assert abs(out - pwm) <= 1, pwm
    assert link.actuator_value(0.0) == -1.0 and link.actuator_value(1.0) == 1.0
    plain = Px4Link(LinkConfig("tcp:127.0.0.1:1"))
    assert plain.actuator_value(0.25) == -0.5  # without a table: linear, -1 off .. +1 full


@pytest.mark.parametrize(
    "pairs, words",
    [
        ([[900, 0.0], [1000, 0.5], [2000, 6.0]], "-1 = 1000 us gives 0.5 L/min"),
        ([[1000, 0.0], [2100, 6.0]], r"\+1 = 2000 us is below"),
    ],
)
def test_a_table_the_px4_output_cannot_follow_is_refused_at_prepare(pairs, words):
    link = Px4Link(LinkConfig("tcp:127.0.0.1:1", pump_calibration=FlowCalibration.from_pairs(pairs)))
    with pytest.raises(LinkError, match=words) as e:
        asyncio.run(link.prepare())
    assert "\n" not in str(e.value)


def test_a_nonlinear_pump_on_px4_flows_what_the_link_asks_and_the_record_agrees(tmp_path):
    mission = load_mission(DEMO, (f"vehicles.flow_calibration={PAIRS}",))
    cal = mission.sprayer.flow_calibration
    assert cal is not None
    emu_dir, run = tmp_path / "emulator", tmp_path / "run"
    run.mkdir()
    # the pump output spans PX4 SITL's fixed 1000-2000 us (the emulator's outputs default to
    # ArduPilot's 1100-1900)
    base = EmulatorConfig(
        base_port=0, speedup=SPEEDUP, boot_s=3.0, autopilot="px4", params=PX4_SIM_OUTPUT, log_dir=emu_dir
    )
    cfg = emulator_config_for(mission, base)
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
            assert isinstance(link, Px4Link)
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
        # the output sat at the table's PWM for the flow, and the emulated pump gave that flow
        assert abs(pwm - cal.pwm_for(level * cal.max_l_min)) <= 1.0, (level, pwm)
        assert l_min == pytest.approx(level * cal.max_l_min, rel=0.02), (level, l_min)
    rec = make_record(run, job_from_mission(mission))
    asked = sum(level * cal.max_l_min / 60.0 * HOLD_S for level in LEVELS)
    assert sprayed > 0.8 * asked
    assert rec["total_l"] == pytest.approx(sprayed, rel=0.02)
