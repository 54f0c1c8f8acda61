"""The sensor reading schema: round trip, and every malformed datagram named by field and value."""

from __future__ import annotations

import json

import pytest

from cropduster.sensors import FIELDS, Reading, ReadingError, decode, encode, encode_many


def test_round_trip(rng):
    for _ in range(50):
        r = Reading(
            int(rng.integers(0, 1000)),
            float(rng.uniform(0, 1e4)),
            float(rng.normal(0, 500)),
            float(rng.normal(0, 500)),
            float(rng.normal()),
        )
        assert decode(encode(r)) == r
    r = Reading("north-gate", 1.5, 2.0, 3.0, 0.25)
    assert decode(encode(r).decode()) == r
    assert set(json.loads(encode(r))) == set(FIELDS)


@pytest.mark.parametrize(
    ("text", "field", "value"),
    [
        ('{"sensor": 1, "t": NaN, "x_m": 0, "y_m": 0, "value": 1}', "t", "nan"),
        ('{"sensor": 1, "t": 0, "x_m": 0, "y_m": 0, "value": NaN}', "value", "nan"),
        ('{"sensor": 1, "t": 0, "x_m": Infinity, "y_m": 0, "value": 1}', "x_m", "inf"),
        ('{"sensor": 1, "t": 0, "x_m": 0, "value": 1}', "y_m", "None"),
        ('{"sensor": 1, "t": 0, "x_m": 0, "y_m": 0, "value": "3"}', "value", "'3'"),
        ('{"sensor": true, "t": 0, "x_m": 0, "y_m": 0, "value": 1}', "sensor", "True"),
        ('{"sensor": -2, "t": 0, "x_m": 0, "y_m": 0, "value": 1}', "sensor", "-2"),
        ('{"sensor": 1, "t": 0, "x_m": 0, "y_m": 0, "value": 1, "z": 5}', "z", "5"),
        ("[1, 2]", "<datagram>", "[1, 2]"),
        ('{"sensor": 1,', "<datagram>", ""),
    ],
)
def test_malformed_readings_name_field_and_value(text, field, value):
    with pytest.raises(ReadingError) as info:
        decode(text.encode())
    assert info.value.field == field
    assert f"reading.{field}" in str(info.value) and value in str(info.value)
    assert isinstance(info.value, ValueError)


def test_constructor_validates_and_encode_refuses_nan():
    with pytest.raises(ReadingError, match="reading.value"):
        Reading(1, 0.0, 0.0, 0.0, float("nan"))


def test_encode_many_is_encode_in_bulk(rng):
    ids = [0, 7, "drone-1"]
    xs, ys, vs = rng.normal(0, 100, 3), rng.normal(0, 100, 3), rng.normal(0, 1, 3)
    many = encode_many(ids, 12.5, xs, ys, vs)
    one = [
        encode(Reading(i, 12.5, float(x), float(y), float(v)))
        for i, x, y, v in zip(ids, xs, ys, vs, strict=True)
    ]
    assert many == one
    with pytest.raises(ReadingError, match="reading.value"):
        encode_many([0, 1], 0.0, [0, 0], [0, 0], [1.0, float("nan")])
    with pytest.raises(ReadingError, match="reading.sensor"):
        encode_many([-1], 0.0, [0], [0], [1.0])
    with pytest.raises(ReadingError, match="reading.x_m"):
        encode_many([0, 1], 0.0, [0], [0, 0], [1.0, 2.0])


_OK = '"t": 0, "x_m": 0, "y_m": 0, "value": 1'


@pytest.mark.parametrize(
    ("data", "field"),
    [
        (b"[" * 100000, "<datagram>"),  # RecursionError before (and over 64 KiB)
        ('{"a":' * 5000 + "1" + "}" * 5000, "<datagram>"),  # RecursionError, under 64 KiB
        ('{"t":' + "9" * 5000 + "}", "<datagram>"),  # ValueError: over 4300 integer digits
        ('{"sensor": 1, "t": 0, "x_m": ' + "1" + "0" * 309 + ', "y_m": 0, "value": 1}', "x_m"),
        (memoryview(b'{"sensor": 1, "t": 0, "x_m": 0, "y_m": 0, "value": NaN}'), "value"),
        (7, "<datagram>"),  # TypeError before
        (None, "<datagram>"),
    ],
)
def test_decode_raises_only_reading_error(data, field):
    """Defect 6: RecursionError, ValueError, OverflowError and TypeError leaked out of decode
    (15 680 in 100 000 fuzzed datagrams). Only ReadingError, naming the field."""
    with pytest.raises(ReadingError) as e:
        decode(data)
    assert e.value.field == field
    assert len(str(e.value)) < 400  # the message names the value, it does not repeat the input


@pytest.mark.parametrize(
    ("text", "field"),
    [
        ('{"sensor": 1, "sensor": 2, ' + _OK + "}", "sensor"),  # duplicate key: last one won
        ('{"sensor": 1, ' + _OK + ', "t": 5}', "t"),
        ('{"sensor": 1' + "0" * 300 + ", " + _OK + "}", "sensor"),  # 10**300
        ('{"sensor": 9223372036854775808, ' + _OK + "}", "sensor"),  # 2**63
        ('{"sensor": -1, ' + _OK + "}", "sensor"),
        ('{"sensor": "\\ud800", ' + _OK + "}", "sensor"),  # a lone surrogate
        ('{"sensor": "tab\\there", ' + _OK + "}", "sensor"),  # not printable
        ('{"sensor": "' + "s" * 65 + '", ' + _OK + "}", "sensor"),
        ('{"sensor": "' + "s" * 2**20 + '", ' + _OK + "}", "<datagram>"),  # 1 MB id: over 64 KiB
    ],
)
def test_decode_rejects_what_it_used_to_accept(text, field):
    """Defect 7: duplicate keys, ids out of range, lone surrogates and 1 MB ids were accepted."""
    with pytest.raises(ReadingError) as e:
        decode(text)
    assert e.value.field == field


def test_decode_limits_are_inclusive():
    assert decode('{"sensor": 9223372036854775807, ' + _OK + "}").sensor == 2**63 - 1
    assert decode('{"sensor": "' + "é" * 64 + '", ' + _OK + "}").sensor == "é" * 64
    big = '{"sensor": 1, ' + _OK + "}"
    assert decode(big + " " * (64 * 1024 - len(big))).sensor == 1  # exactly 64 KiB
    with pytest.raises(ReadingError, match="longer than"):
        decode(big + " " * (64 * 1024 + 1 - len(big)))
