"""Signed sensor datagrams and the sensor registry: a forged, replayed, unsigned or unregistered
datagram is refused with its reason; a registered sensor reporting from elsewhere is seen."""

from __future__ import annotations

import hashlib
import hmac

import numpy as np
import pytest

from cropduster.sensors import Reading, ReadingError
from cropduster.sensors.auth import AuthError, SensorKeys, Verifier, read_keys, sign, split
from cropduster.sensors.registry import SensorRegistry, read_registry

KEY = bytes(range(32))
OTHER = bytes(range(1, 33))


def test_the_mac_is_hmac_sha256_of_the_body_as_sent():
    """The documented construction, rebuilt here from the standard library alone."""
    datagram = sign(Reading(7, 12.5, 40.0, 80.0, 1.25), 1042, KEY)
    assert datagram.startswith(b'{"sensor":7,"t":12.5,"x_m":40.0,"y_m":80.0,"value":1.25,"ctr":1042,"mac":"')
    body = datagram[: datagram.index(b',"mac"')] + b"}"
    mac = datagram[datagram.index(b'"mac":"') + 7 : -2].decode()
    assert mac == hmac.new(KEY, body, hashlib.sha256).hexdigest()
    assert split(datagram) == (body, bytes.fromhex(mac))


def test_a_genuine_datagram_opens_and_each_attack_is_refused_with_its_reason():
    v = Verifier(SensorKeys({7: KEY}), registered=frozenset({7, 8}))
    r = Reading(7, 1.0, 2.0, 3.0, 4.0)
    assert v.open(sign(r, 5, KEY)) == r
    cases = {
        "replayed": sign(r, 5, KEY),  # the same counter again
        "forged": sign(Reading(7, 1.0, 2.0, 3.0, 400.0), 6, OTHER),
        "unregistered": sign(Reading(99, 1.0, 2.0, 3.0, 4.0), 1, KEY),
        "unsigned": b'{"sensor":7,"t":1.0,"x_m":2.0,"y_m":3.0,"value":4.0}',
    }
    for reason, data in cases.items():
        with pytest.raises(AuthError) as exc:
            v.open(data)
        assert exc.value.kind == reason, (reason, exc.value)
    tampered = sign(Reading(7, 1.0, 2.0, 3.0, 4.0), 9, KEY).replace(b'"value":4.0', b'"value":9.0')
    with pytest.raises(AuthError, match="does not match"):
        v.open(tampered)
    with pytest.raises(AuthError) as exc:  # registered, but no key for it and none shared
        v.open(sign(Reading(8, 1.0, 2.0, 3.0, 4.0), 1, KEY))
    assert exc.value.kind == "unregistered"
    assert v.open(sign(r, 10, KEY)) == r  # a later counter is still accepted


def test_a_shared_key_serves_every_sensor_and_counters_are_per_sensor():
    v = Verifier(SensorKeys(shared=KEY))
    assert v.open(sign(Reading(1, 0.0, 0.0, 0.0, 1.0), 3, KEY)).sensor == 1
    assert v.open(sign(Reading(2, 0.0, 0.0, 0.0, 1.0), 3, KEY)).sensor == 2


def test_malformed_signed_datagrams_name_the_field():
    v = Verifier(SensorKeys(shared=KEY))
    with pytest.raises(ReadingError, match="reading.ctr"):
        v.open(b'{"sensor":1,"t":0,"x_m":0,"y_m":0,"value":1,"ctr":-1,"mac":"00"}')
    with pytest.raises(ReadingError, match="reading.value"):
        v.open(b'{"sensor":1,"t":0,"x_m":0,"y_m":0,"value":"x","ctr":1,"mac":"00"}')
    assert not isinstance(_raised(v, b"not json"), AuthError)  # malformed, not merely unsigned


def _raised(v: Verifier, data: bytes) -> Exception:
    try:
        v.open(data)
    except Exception as exc:  # noqa: BLE001 - the test inspects what was raised
        return exc
    raise AssertionError("no error")


def test_keys_file_and_registry_file_errors_name_file_and_line(tmp_path):
    keys = read_keys("keys.csv", f"id,key\n# a comment\n3,{KEY.hex()}\n*,{OTHER.hex()}\n")
    assert keys.key_for(3) == KEY and keys.key_for("drone-1") == OTHER
    with pytest.raises(ReadingError, match="keys.csv:2.*at least 16 bytes"):
        read_keys("keys.csv", "id,key\n3,abcd\n")
    with pytest.raises(ReadingError, match="keys.csv:1.*hex"):
        read_keys("keys.csv", "3,zz\n")
    reg = read_registry("reg.csv", f"id,x_m,y_m,key\n0,10,20,{KEY.hex()}\nnorth-7,30.5,40,\n", 2.0)
    assert reg.ids == (0, "north-7") and reg.keys.key_for(0) == KEY and reg.keys.key_for("north-7") is None
    with pytest.raises(ReadingError, match="reg.csv: row 3, x_m"):
        read_registry("reg.csv", "id,x_m,y_m\n0,1,2\n1,east,2\n", 2.0)
    with pytest.raises(ReadingError, match="registered twice"):
        read_registry("reg.csv", "id,x_m,y_m\n0,1,2\n0,3,4\n", 2.0)
    with pytest.raises(ReadingError, match="header"):
        read_registry("reg.csv", "sensor,x,y\n0,1,2\n", 2.0)


def test_a_registered_sensor_is_bound_to_its_position_within_the_tolerance():
    reg = SensorRegistry.from_positions(np.array([[0.0, 0.0], [10.0, 0.0]]), 1.5, mobile=["drone-1"])
    slots = reg.slots([0, 1, 5, "drone-1", None])
    assert slots.tolist() == [0, 1, -1, 2, -1]
    xy = np.array([[1.0, 1.0], [12.0, 0.0], [0.0, 0.0], [500.0, 3.0], [0.0, 0.0]])
    # 0 is 1.41 m off (inside 1.5), 1 is 2 m off; a mobile sensor has no position to be off from
    assert reg.misplaced(slots, xy).tolist() == [False, True, False, False, False]


def test_the_reference_sender_signs_what_the_verifier_opens(capsys):
    """`cropduster sensor-send` over a real UDP socket on loopback; two datagrams, counters rising."""
    import argparse
    import socket

    from cropduster.cli import sensor_send

    rx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    rx.bind(("127.0.0.1", 0))
    rx.settimeout(5)
    port = rx.getsockname()[1]
    p = argparse.ArgumentParser()
    sensor_send.configure(p)
    v = Verifier(SensorKeys(shared=KEY))
    for value in (1.5, 2.5):
        args = p.parse_args(
            [
                "--to",
                f"udp:127.0.0.1:{port}",
                "--key",
                KEY.hex(),
                "--sensor",
                "3",
                "--x-m",
                "10",
                "--y-m",
                "20",
                "--value",
                str(value),
                "--t",
                "5",
            ]
        )
        assert sensor_send.run(args) == 0
        r = v.open(rx.recv(65536))
        assert (r.sensor, r.t, r.x_m, r.y_m, r.value) == (3, 5.0, 10.0, 20.0, value)
    rx.close()
    bad = p.parse_args(["--to", "tcp:127.0.0.1:1", "--key", KEY.hex()])
    assert sensor_send.run(bad) == 2
    assert "--to = 'tcp:127.0.0.1:1': must be udp:HOST:PORT" in capsys.readouterr().err
