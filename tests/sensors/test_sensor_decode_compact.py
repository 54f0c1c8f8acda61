"""decode reads the compact form (what `encode` and a sensor network write) without the JSON
parser; the parser's path is the truth it must equal, reading for reading and error for error."""

from __future__ import annotations

import json

from hypothesis import given
from hypothesis import strategies as st

from cropduster.sensors import Reading, ReadingError, decode, encode
from cropduster.sensors.readings import MAX_SENSOR_ID, _decode_compact, _decode_json

# JSON number tokens as sources write them: repr floats, integers, exponents, signs, zeros
_FLOATS = st.floats(allow_nan=False, allow_infinity=False)
_TOKENS = st.one_of(
    _FLOATS.map(repr),
    st.integers(-(10**35), 10**35).map(str),
    st.sampled_from(
        ["0", "-0", "-0.0", "0.0", "1e5", "1E+5", "2.5e-3", "1e308", "1e309", "-1e400", "1.0e-400"]
    ),
    st.from_regex(r"-?(0|[1-9][0-9]{0,40})(\.[0-9]{1,45})?([eE][-+]?[0-9]{1,4})?", fullmatch=True),
)
_IDS = st.one_of(st.integers(0, 2**64).map(str), st.sampled_from(["-1", "01", '"a"', "1.5", "true"]))


def outcome(fn, data):
    """What `fn` makes of `data`: the reading's repr (so 0.0 and -0.0 differ) or the error's text."""
    try:
        return repr(fn(data))
    except ReadingError as exc:
        return f"ReadingError: {exc}"


@given(_IDS, _TOKENS, _TOKENS, _TOKENS, _TOKENS)
def test_compact_datagrams_decode_as_the_parser_reads_them(sensor, t, x, y, v):
    data = f'{{"sensor":{sensor},"t":{t},"x_m":{x},"y_m":{y},"value":{v}}}'.encode()
    assert outcome(decode, data) == outcome(_decode_json, data)


@given(st.integers(0, MAX_SENSOR_ID), _FLOATS, _FLOATS, _FLOATS, _FLOATS)
def test_every_encoded_reading_takes_the_compact_path(sensor, t, x, y, v):
    r = Reading(sensor, t, x, y, v)
    data = encode(r)
    assert _decode_compact(data) == r  # never the parser's path for what we write ourselves
    assert repr(decode(data)) == repr(r)


@given(st.binary(max_size=120), st.integers(0, 80))
def test_any_bytes_spliced_into_a_datagram_decode_as_the_parser_reads_them(junk, at):
    base = b'{"sensor":3,"t":12.5,"x_m":-4.25,"y_m":1e-3,"value":0.5}'
    data = base[:at] + junk + base[at:]
    assert outcome(decode, data) == outcome(_decode_json, data)


def test_the_parser_still_names_the_field_of_a_compact_datagram_out_of_range():
    for data, field in (
        (b'{"sensor":9223372036854775808,"t":1,"x_m":0,"y_m":0,"value":1}', "reading.sensor"),
        (b'{"sensor":1,"t":1e400,"x_m":0,"y_m":0,"value":1}', "reading.t"),
        (b'{"sensor":1,"t":1,"x_m":0,"y_m":0,"value":-1e999}', "reading.value"),
    ):
        assert _decode_compact(data) is None
        try:
            decode(data)
        except ReadingError as exc:
            assert exc.key == field, (data, str(exc))
        else:
            raise AssertionError(data)
    assert json.loads(b'{"sensor":1,"t":-0,"x_m":0,"y_m":0,"value":1}')["t"] == 0
    assert repr(decode(b'{"sensor":1,"t":-0,"x_m":0,"y_m":0,"value":1}').t) == "0.0"  # an int token
