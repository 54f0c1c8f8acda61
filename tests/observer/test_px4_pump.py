"""The observer's pump readback on PX4: PWM_MAIN_FUNCn and PX4's bytewise integer parameters,
with the figures PX4 SITL (main, v1.18-dev, SIH) sent (docs/autopilot-notes.md#px4-payload)."""

from __future__ import annotations

import asyncio

import pytest

from cropduster.errors import LinkError
from cropduster.link.codec import mavlink as M
from cropduster.observer.link import ObserverLink, param_number

# PX4 SITL's PARAM_VALUE of PWM_MAIN_FUNC5 after PARAM_SET 301, and of MAV_SYS_ID 1 (INT32)
PX4_FUNC_301 = 4.217908377617699e-43
PX4_SYSID_1 = 1.401298464324817e-45


def test_px4_integer_parameters_are_read_bytewise_and_ardupilots_as_floats():
    assert param_number(PX4_FUNC_301, M.MAV_PARAM_TYPE_INT32, True) == 301
    assert param_number(PX4_SYSID_1, M.MAV_PARAM_TYPE_INT32, True) == 1
    assert param_number(22.0, M.MAV_PARAM_TYPE_INT8, False) == 22.0
    assert param_number(0.25, M.MAV_PARAM_TYPE_REAL32, True) == 0.25


def _px4_link(params: dict[str, float]) -> ObserverLink:
    link = ObserverLink("udpout:127.0.0.1:18570", lambda *_: None)
    link.sysid, link.autopilot = 1, M.MAV_AUTOPILOT_PX4
    link.params.update(params)
    return link


def test_a_px4_pump_on_actuator_set_1_reads_sih_s_fixed_pwm_range():
    """PX4 SITL answers PWM_MAIN_FUNC9 but has no PWM_MAIN_MIN9 / MAX9; its simulated outputs
    run 1000..2000 us (SERVO_OUTPUT_RAW measured: -1 -> 1000, +1 -> 2000)."""
    pump = asyncio.run(_px4_link({"PWM_MAIN_FUNC9": 301.0}).read_pump(9, 0.5))
    assert (pump.channel, pump.min_us, pump.max_us, pump.function) == (9, 1000.0, 2000.0, 301)
    assert pump.fraction(2000.0) == 1.0 and pump.fraction(900.0) == 0.0  # 900: disarmed


@pytest.mark.parametrize("fn", [0.0, 101.0])
def test_a_px4_output_not_on_an_actuator_set_is_no_pump_output(fn):
    """0 (disabled) or a motor (101) is not what DO_SET_ACTUATOR drives: one line naming it."""
    with pytest.raises(LinkError, match=rf"PWM_MAIN_FUNC9 = {int(fn)} .*301"):
        asyncio.run(_px4_link({"PWM_MAIN_FUNC9": fn}).read_pump(9, 0.5))
