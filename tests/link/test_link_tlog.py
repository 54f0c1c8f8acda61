"""The .tlog writer, read back by pymavlink; connection-string parsing."""

from __future__ import annotations

import struct

import pytest

from cropduster.link.codec import mavlink as M
from cropduster.link.codec import new_mavlink
from cropduster.link.tlog import TlogWriter
from cropduster.link.transport import Endpoint, parse_connection
from tests.link_helpers import read_tlog


def _frame(mav, msg) -> bytes:
    mav.send(msg)
    return mav.file.take()


def test_tlog_records_read_back_by_pymavlink_with_their_stamps(tmp_path):
    ours, theirs = new_mavlink(255, 190), new_mavlink(1, 1)
    frames = [
        (1_700_000_000.25, _frame(ours, M.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3))),
        (
            1_700_000_000.5,
            _frame(
                theirs,
                M.MAVLink_global_position_int_message(
                    10, -353632620, 1491652370, 584000, 10000, 1, 2, 3, 4500
                ),
            ),
        ),
        (
            1_700_000_001.0,
            _frame(
                ours, M.MAVLink_command_long_message(1, 1, M.MAV_CMD_DO_SET_SERVO, 0, 9, 1500, 0, 0, 0, 0, 0)
            ),
        ),
    ]
    path = tmp_path / "run" / "vehicle-1.tlog"
    w = TlogWriter(path)
    for t, f in frames:
        w.write(f, t_s=t)
    # flushed per record: readable while the writer is still open (a killed service's log)
    got = read_tlog(path)
    w.close()
    assert [m.get_type() for m in got] == ["HEARTBEAT", "GLOBAL_POSITION_INT", "COMMAND_LONG"]
    assert [m._timestamp for m in got] == pytest.approx([t for t, _ in frames], abs=1e-6)
    assert [m.get_srcSystem() for m in got] == [255, 1, 255]
    assert got[1].lat == -353632620 and got[2].param2 == 1500
    raw = path.read_bytes()
    assert struct.unpack(">Q", raw[:8])[0] == 1_700_000_000_250_000  # big-endian microseconds
    assert raw[8 : 8 + len(frames[0][1])] == frames[0][1]
    assert w.records == 3


def test_tlog_appends_and_ignores_writes_after_close(tmp_path):
    mav = new_mavlink(255, 190)
    path = tmp_path / "a.tlog"
    with TlogWriter(path, clock=lambda: 5.0) as w:
        w.write(_frame(mav, M.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3)))
    w.write(b"\xfd late")  # after close: nothing, no exception
    with TlogWriter(path, clock=lambda: 6.0) as w:
        w.write(_frame(mav, M.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3)))
    assert [m._timestamp for m in read_tlog(path)] == [5.0, 6.0]


@pytest.mark.parametrize(
    "text, ep",
    [
        ("tcp:127.0.0.1:5760", Endpoint("tcp", "127.0.0.1", 5760)),
        ("udpin:0.0.0.0:14550", Endpoint("udpin", "0.0.0.0", 14550)),
        ("udp:0.0.0.0:14550", Endpoint("udpin", "0.0.0.0", 14550)),  # pymavlink's alias
        ("udpout:192.168.1.5:14550", Endpoint("udpout", "192.168.1.5", 14550)),
        ("/dev/ttyUSB0", Endpoint("serial", device="/dev/ttyUSB0", baud=57600)),
        ("/dev/ttyACM0,921600", Endpoint("serial", device="/dev/ttyACM0", baud=921600)),
    ],
)
def test_connection_strings(text, ep):
    assert parse_connection(text) == ep


@pytest.mark.parametrize(
    "text, fragment",
    [
        ("tcp:127.0.0.1", "expected tcp:HOST:PORT"),
        ("tcp:127.0.0.1:port", "port 'port' is not an integer"),
        ("udpout:h:70000", "outside 0..65535"),
        ("/dev/ttyUSB0,fast", "baud 'fast'"),
        ("ftp:host:21", "expected tcp:HOST:PORT"),
    ],
)
def test_bad_connection_strings_name_the_problem(text, fragment):
    with pytest.raises(ValueError, match=fragment) as err:
        parse_connection(text)
    assert repr(text) in str(err.value)


@pytest.mark.parametrize(
    "text, fragment",
    [
        (
            "tcp://127.0.0.1:5760",
            "host '//127.0.0.1' is not an IP address or a host name (write tcp:HOST:PORT, without '//')",
        ),
        ("udpout:[::1]:14550", "host '[::1]' is not an IP address or a host name"),
        ("tcp:no-such-host.invalid:5760", "host 'no-such-host.invalid' does not resolve"),
    ],
)
def test_a_connection_that_cannot_resolve_is_refused_before_connecting(text, fragment):
    from cropduster.link.transport import resolve_connection

    with pytest.raises(ValueError) as err:
        resolve_connection(text)
    assert fragment in str(err.value) and repr(text) in str(err.value)
    assert "\n" not in str(err.value)
    assert resolve_connection("tcp:localhost:5760") == Endpoint("tcp", "localhost", 5760)
    assert resolve_connection("/dev/ttyUSB0") == Endpoint("serial", device="/dev/ttyUSB0")


def test_the_pump_level_is_quantised_at_the_link_in_steps_of_one_percent():
    from cropduster.link.vehicle import RATE_STEP, LinkConfig, check_spray_rate, spray_level

    assert RATE_STEP == 0.01
    assert [spray_level(f) for f in (0.0, 0.004, 0.006, 0.4537, 0.999, 1.2, -0.3)] == [
        0.0,
        0.0,
        0.01,
        0.45,
        1.0,
        1.0,
        0.0,
    ]
    assert spray_level(spray_level(0.4537)) == spray_level(0.4537)  # a level is its own level
    assert check_spray_rate(0.4537) == 0.45  # what every backend's set_spray sends
    with pytest.raises(ValueError, match="must be in"):
        check_spray_rate(1.2)

    from tests.service_helpers import FakeLink

    link = FakeLink(1)
    assert link.spray_level(0.4537) == 0.45
    assert link.frame_listeners == []  # the frame hook, declared by VehicleLink
    cfg = LinkConfig("tcp:127.0.0.1:5760", autopilot="px4", spray_method="sprayer", link_loss_action="rtl")
    assert (cfg.autopilot, cfg.spray_method, cfg.link_loss_action) == ("px4", "sprayer", "rtl")
    with pytest.raises(ValueError, match="autopilot = 'apm': must be one of"):
        LinkConfig("tcp:127.0.0.1:5760", autopilot="apm")


def test_signing_key_from_a_file_hex_or_raw(tmp_path):
    from cropduster.link.codec import signing_key_from_file

    key = bytes(range(32))
    (tmp_path / "hex").write_text(key.hex() + "\n")
    (tmp_path / "raw").write_bytes(key)
    (tmp_path / "bad").write_text("not a key")
    assert signing_key_from_file(tmp_path / "hex") == key
    assert signing_key_from_file(tmp_path / "raw") == key
    with pytest.raises(ValueError, match="64 hex digits or 32 raw bytes, got 9 bytes"):
        signing_key_from_file(tmp_path / "bad")
    with pytest.raises(ValueError, match="signing_key_file = .*missing"):
        signing_key_from_file(tmp_path / "missing")


def test_garbage_and_impossible_telemetry_leave_the_link_state_intact(tmp_path):
    """Bytes straight into the link's receive path: garbage, a bad CRC and an impossible latitude
    are counted and skipped; the good frames around them are used and logged."""
    from cropduster.link.ardupilot import ArduPilotLink
    from cropduster.link.vehicle import LinkConfig
    from cropduster_sim.emulator import DEFAULT_HOME

    link = ArduPilotLink(
        LinkConfig("tcp:127.0.0.1:1", origin=DEFAULT_HOME, tlog=tmp_path / "vehicle-{sysid}.tlog")
    )
    v = new_mavlink(1, 1)
    lat, lon = DEFAULT_HOME.to_geodetic(30.0, 40.0)[:2]
    good = _frame(
        v,
        M.MAVLink_global_position_int_message(0, round(lat * 1e7), round(lon * 1e7), 0, 10_000, 100, 0, 0, 0),
    )
    bad_crc = bytearray(good)
    bad_crc[-3] ^= 0xFF
    impossible = _frame(v, M.MAVLink_global_position_int_message(0, 950_000_000, 0, 0, 0, 0, 0, 0, 0))
    link._on_bytes(
        b"\x00garbage\xfe\x01"
        + _frame(v, M.MAVLink_heartbeat_message(2, 3, 81, 4, 4, 3))
        + bytes(bad_crc)
        + good
        + impossible
    )
    s = link.state
    assert s.mode == "GUIDED" and s.system_id == 1
    assert (round(s.x_m, 2), round(s.y_m, 2), s.alt_m) == (30.0, 40.0, 10.0)
    assert (s.vx_m_s, s.vy_m_s) == (0.0, 1.0)  # NED vx = 1 m/s north -> ENU y
    assert link.handler_errors == 1 and link.parser.stats.bad["crc"] >= 1
    link.tlog.close()
    assert [m.get_type() for m in read_tlog(tmp_path / "vehicle-1.tlog")] == [
        "HEARTBEAT",
        "GLOBAL_POSITION_INT",
        "GLOBAL_POSITION_INT",
    ]
