"""The sensor reading schema: round trip, and every malformed datagram named by field and value."""

from __future__ import annotations

import json

import pytest

from cropduster.sensors import FIELDS, Reading, ReadingError, decode, encode, encode_many


def test_round_trip(rng):
    for _ in range(50):
        r = Reading(int(rng.integers(0, 1000)), float(rng.uniform(0, 1e4)),
                    float(rng.normal(0, 500)), float(rng.normal(0, 500)), float(rng.normal()))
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
        ('[1, 2]', "<datagram>", "[1, 2]"),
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
    one = [encode(Reading(i, 12.5, float(x), float(y), float(v)))
           for i, x, y, v in zip(ids, xs, ys, vs, strict=True)]
    assert many == one
    with pytest.raises(ReadingError, match="reading.value"):
        encode_many([0, 1], 0.0, [0, 0], [0, 0], [1.0, float("nan")])
    with pytest.raises(ReadingError, match="reading.sensor"):
        encode_many([-1], 0.0, [0], [0], [1.0])
    with pytest.raises(ReadingError, match="reading.x_m"):
        encode_many([0, 1], 0.0, [0], [0, 0], [1.0, 2.0])
