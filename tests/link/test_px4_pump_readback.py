"""The PX4 link's pump readback: output ``pump_servo``'s PWM from the SERVO_OUTPUT_RAW frames
PX4 streams unasked, with the figures PX4 SITL (SIH, PWM_MAIN_FUNC9 = 301) reported: 1000 µs
after DO_SET_ACTUATOR -1, 2000 µs after +1, 900 µs disarmed."""

from __future__ import annotations

import pytest
from pymavlink.dialects.v20 import common as mav2

from cropduster.link.px4 import servo_raw

SITL_SERVO_RAW = dict(time_usec=21064000, port=0, **{f"servo{i}_raw": 1750 for i in range(1, 9)})


def _frame(port: int = 0, **servos: int) -> bytes:
    """A MAVLink 2 SERVO_OUTPUT_RAW frame as PX4 sends it (outputs 9..16 default 0)."""
    link = mav2.MAVLink(None, srcSystem=1, srcComponent=1)
    fields = {**{f"servo{i}_raw": 0 for i in range(9, 17)}, **SITL_SERVO_RAW, "port": port, **servos}
    return bytes(mav2.MAVLink_servo_output_raw_message(**fields).pack(link))


@pytest.mark.parametrize("pwm", [900, 1000, 2000])
def test_output_9_reads_as_px4_sitl_reported_it(pwm):
    assert servo_raw(_frame(servo9_raw=pwm), 9) == pwm


def test_outputs_1_to_8_and_16_are_read_from_their_own_fields():
    f = _frame(servo3_raw=1234, servo16_raw=1999)
    assert servo_raw(f, 3) == 1234 and servo_raw(f, 16) == 1999 and servo_raw(f, 1) == 1750


def test_a_trimmed_mavlink_2_payload_reads_the_trimmed_outputs_as_0():
    """MAVLink 2 drops the payload's trailing zeros: servo9..16 all 0 are not on the wire."""
    f = _frame()
    assert f[1] < 37 and servo_raw(f, 9) == 0


def test_another_port_or_message_is_not_the_pump():
    assert servo_raw(_frame(port=1, servo9_raw=2000), 9) is None
    link = mav2.MAVLink(None, srcSystem=1, srcComponent=1)
    hb = bytes(mav2.MAVLink_heartbeat_message(2, 12, 29, 0, 3, 3).pack(link))
    assert servo_raw(hb, 9) is None and servo_raw(b"", 9) is None
