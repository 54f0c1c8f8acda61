"""The emulator against figures measured on real ArduCopter 4.7 SITL (issue 8; DESIGN §4a).

Each test names the SITL figure it asserts (copter.parm defaults, --model +, speedup 1), with
the tolerance the issue states. Vehicles are driven directly (sim.testing.Direct: no sockets,
no wall time), so the figures are in simulated seconds and do not depend on machine load.
"""

from __future__ import annotations

import math

import pytest

from cropduster.link.codec import mavlink as M
from sim.testing import Direct

ACC = M.MAV_RESULT_ACCEPTED


def param_set(d: Direct, name: str, value: float) -> None:
    d.deliver(M.MAVLink_param_set_message(1, 1, name.encode(), value, M.MAV_PARAM_TYPE_REAL32))


# ---------------------------------------------------------------- item 9: constrained at use
def test_absurd_nav_params_are_stored_and_the_copter_still_flies():
    # SITL: WPNAV_ACCEL = -100 and WPNAV_SPEED = 300 are stored and echoed, and a 25 m goto
    # still flies (6.3 s); the emulator used to raise "math domain error" on every tick
    d = Direct()
    d.fly(10.0)
    param_set(d, "WPNAV_ACCEL", -100.0)
    param_set(d, "WPNAV_SPEED", 300.0)
    echoed = {m.param_id: m.param_value for m in d.ch.of("PARAM_VALUE")}
    assert echoed["WPNAV_ACCEL"] == -100.0 and echoed["WPNAV_SPEED"] == 300.0  # as sent
    d.local(25.0, 0.0, -10.0)
    d.run(15.0)
    assert abs(d.v.n - 25.0) < 1.0 and d.v.ground_speed < 0.2


EXTREMES = (-1e38, -1.0, 0.0, 1e38)
USED = ("WPNAV_ACCEL", "WPNAV_SPEED", "WPNAV_SPEED_UP", "WPNAV_SPEED_DN", "LAND_SPEED",
        "LAND_ALT_LOW", "RTL_ALT", "RTL_SPEED", "BATT_CAPACITY", "BATT_LOW_MAH",
        "SIM_AIRSPEED_MAX", "SIM_TANK_L", "SIM_PUMP_LPS", "SIM_WIND_N", "SIM_WIND_E",
        "FENCE_RADIUS", "FENCE_ALT_MAX", "FS_GCS_TIMEOUT", "DISARM_DELAY", "SPRAY_PUMP_RATE",
        "SPRAY_SPINNER", "SERVO9_MIN", "SERVO9_MAX", "WPNAV_RADIUS")


@pytest.mark.parametrize("name", USED)
def test_no_parameter_value_breaks_the_tick(name):
    # issue 7 defect 3: whatever a parameter says, physics, timers and failsafes keep running
    # (Direct.run calls Vehicle.update directly, so any exception in the tick fails the test)
    for value in EXTREMES:
        d = Direct()
        d.fly(10.0)
        d.command(M.MAV_CMD_DO_SPRAYER, 1)
        d.local(20.0, 5.0, -8.0)
        param_set(d, name, value)
        d.run(1.0)
        d.command(M.MAV_CMD_DO_SET_MODE, 1, 6)  # RTL: climb, return, land
        d.run(3.0)
        # a 50 m/s wind beats any copter, and RTL_ALT 3 km (its upper limit) is a long climb
        if not name.startswith("SIM_WIND") and not (name == "RTL_ALT" and value > 0):
            for _ in range(400):
                if not d.v.armed:
                    break
                d.run(1.0)
            assert d.v.landed and not d.v.armed and math.hypot(d.v.n, d.v.e) < 3.0, \
                (name, value, d.v.events[-3:])
        for mid in (1, 24, 30, 32, 33, 36, 74, 147, 242):
            msg = d.v.build(mid)
            if msg is not None:
                msg.pack(d.gcs)  # every telemetry message still packs
        v = d.v
        assert all(map(math.isfinite, (v.n, v.e, v.d, v.vn, v.ve, v.vd, v.tank_l))), \
            (name, value)
