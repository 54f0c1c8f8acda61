"""Property-based fuzzing of every input boundary: the sensor-datagram decoder, the MAVLink
frame parser, the mission loader and the emulator's sockets.

Examples are bounded and derandomised in CI (profile "ci" in conftest.py, about a minute in all);
``pytest tests/test_fuzz.py --fuzz-long`` runs FUZZ_LONG_FACTOR times as many, with random seeds.
"""

from __future__ import annotations

import copy
import math
import socket
import time
import tomllib
from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from cropduster.config import mission_from_dict
from cropduster.errors import ConfigError
from cropduster.link import codec
from cropduster.link.codec import FrameParser, mavlink, new_mavlink
from cropduster.sensors import FIELDS, Reading, ReadingError, decode, encode

ROOT = Path(__file__).resolve().parents[1]
MISSIONS = sorted((ROOT / "missions").glob("*.toml"))


def examples(n: int) -> settings:
    """n examples in CI; the loaded profile scales them (--fuzz-long: FUZZ_LONG_FACTOR x)."""
    return settings(max_examples=max(1, n * settings.default.max_examples // 100))


# ---------------------------------------------------------------------------- sensors.decode
_numbers = st.one_of(
    st.integers(min_value=-(10**30), max_value=10**30),
    st.floats(),
    st.sampled_from([10**309, -(10**309), 10**300, 2**63, 2**63 - 1, -1]),
)
_json_scalars = st.one_of(st.none(), st.booleans(), _numbers, st.text(max_size=80))
_json_values = st.recursive(
    _json_scalars,
    lambda kids: st.one_of(
        st.lists(kids, max_size=4), st.dictionaries(st.text(max_size=8), kids, max_size=4)
    ),
    max_leaves=12,
)


def _json_text(obj: object) -> str:
    import json

    try:
        return json.dumps(obj, allow_nan=True)
    except (ValueError, OverflowError):  # ints over 4300 digits: str() refuses them too
        return "0"


@st.composite
def datagrams(draw) -> object:
    """Readings with fields replaced, removed, duplicated or added; raw bytes and text; junk
    types; and valid readings cut or with bytes flipped."""
    kind = draw(st.integers(0, 5))
    base = {"sensor": 3, "t": 1.5, "x_m": 2.0, "y_m": 3.0, "value": 0.25}
    if kind == 0:
        obj = dict(base)
        for k in draw(st.lists(st.sampled_from(FIELDS + ("zz",)), max_size=3)):
            obj[k] = draw(_json_values)
        for k in draw(st.lists(st.sampled_from(FIELDS), max_size=2)):
            obj.pop(k, None)
        text = _json_text(obj)
        if draw(st.booleans()):  # a duplicate key
            k = draw(st.sampled_from(FIELDS))
            text = text[:-1] + f', "{k}": ' + _json_text(draw(_json_values)) + "}"
        return text.encode() if draw(st.booleans()) else text
    if kind == 1:
        return draw(st.binary(max_size=300))
    if kind == 2:
        return draw(st.text(max_size=300))
    if kind == 3:
        good = bytearray(encode(Reading(7, 1.0, 2.0, 3.0, 4.0)))
        for i in draw(st.lists(st.integers(0, len(good) - 1), max_size=4)):
            good[i] = draw(st.integers(0, 255))
        return bytes(good[: draw(st.integers(0, len(good)))])
    if kind == 4:
        depth = draw(st.integers(1, 3000))
        return draw(st.sampled_from(["[" * depth, '{"a":' * depth, "[" * depth + "]" * depth]))
    return draw(
        st.one_of(
            st.integers(),
            st.none(),
            st.lists(st.integers(), max_size=3),
            st.binary(max_size=50).map(memoryview),
            st.binary(max_size=50).map(bytearray),
        )
    )


@examples(4000)
@given(datagrams())
def test_decode_raises_only_reading_error(data):
    try:
        r = decode(data)
    except ReadingError as exc:
        str(exc).encode("utf-8")  # the message itself is printable and loggable
        return
    assert isinstance(r, Reading)
    for name in FIELDS[1:]:
        assert math.isfinite(getattr(r, name))
    s = r.sensor
    assert (isinstance(s, int) and 0 <= s < 2**63) or (
        isinstance(s, str) and 0 < len(s) <= 64 and s.isprintable()
    )


# ---------------------------------------------------------------------------- FrameParser
def _genuine_frames(seed: int, n: int) -> list[bytes]:
    tx = new_mavlink(3, 1)
    out = []
    for i in range(n):
        m = [
            mavlink.MAVLink_heartbeat_message(6, 8, 0, seed % 256, 0, 3),
            mavlink.MAVLink_param_value_message(b"P%d" % i, float(seed), 9, 100, i),
            mavlink.MAVLink_gps_raw_int_message(i, 3, seed, -seed, 5, 1, 2, 3, 4, 9),
        ][i % 3]
        out.append(bytes(m.pack(tx)))
    return out


_marker_junk = st.lists(
    st.one_of(
        st.binary(max_size=40),
        st.sampled_from([b"\xfe", b"\xfd", b"\xfd\x00\x00", b"\xfd\x01", b"\xfe\xff"]).flatmap(
            lambda b: st.integers(1, 200).map(lambda k: b * k)
        ),
        st.builds(lambda f, k: f[:k], st.sampled_from(_genuine_frames(9, 3)), st.integers(1, 40)),
    ),
    max_size=12,
).map(b"".join)


class _Costs:
    """Counts what the parser spends: CRC calls and bytes handed to pymavlink's decoder."""

    def __init__(self, monkeypatch, parser: FrameParser) -> None:
        self.crc_calls = 0
        self.decoded = 0
        crc, dec = codec.x25_crc, parser.mav.decode

        def counting_crc(data):
            self.crc_calls += 1
            return crc(data)

        def counting_decode(buf):
            self.decoded += len(buf)
            return dec(buf)

        monkeypatch.setattr(codec, "x25_crc", counting_crc)
        parser.mav.decode = counting_decode


@examples(1000)
@given(
    junk=_marker_junk,
    n=st.integers(1, 6),
    seed=st.integers(0, 2**16),
    cuts=st.lists(st.integers(1, 64), max_size=8),
)
def test_frame_parser_never_raises_costs_o_bytes_and_finds_every_genuine_frame(junk, n, seed, cuts):
    with pytest.MonkeyPatch.context() as mp:
        p = FrameParser(new_mavlink(255, 190))
        cost = _Costs(mp, p)
        good = _genuine_frames(seed, n)
        stream = junk + b"".join(good) + bytes(300)  # trailing zeros complete any false start
        got, i = [], 0
        for c in cuts:
            got += p.feed(stream[i : i + c])
            i += c
        got += p.feed(stream[i:])
        while p.pending:
            got += p.resync()
    assert cost.crc_calls <= len(stream)
    assert cost.decoded <= len(stream)  # decoded frames never overlap
    bufs = [bytes(m.get_msgbuf()) for m in got]
    it = iter(bufs)
    assert all(any(b == g for b in it) for g in good), "a genuine frame after garbage was lost"


@examples(300)
@given(st.binary(min_size=0, max_size=5000))
def test_frame_parser_on_random_bytes(data):
    p = FrameParser(new_mavlink(255, 190))
    for i in range(0, len(data), 700):
        p.feed(data[i : i + 700])
    assert p.pending <= 280 + 13  # at most one incomplete frame is held


# ---------------------------------------------------------------------------- load_mission
_toml_values = st.one_of(
    st.integers(min_value=-(2**63), max_value=2**63 - 1),
    st.floats(),
    st.booleans(),
    st.text(max_size=20),
    st.sampled_from([1e300, -1e300, 1e-300, 0, -1, 4096, 10**18]),
    st.lists(st.one_of(st.floats(), st.integers(-5, 5)), max_size=4),
    st.lists(st.lists(st.floats(-10, 10), min_size=2, max_size=3), max_size=5),
    st.dictionaries(st.text(max_size=6), st.integers(-3, 3), max_size=2),
)


def _paths(tree, prefix=()):
    if isinstance(tree, dict):
        for k, v in tree.items():
            yield (*prefix, k)
            yield from _paths(v, (*prefix, k))
    elif isinstance(tree, list):
        for i, v in enumerate(tree):
            yield (*prefix, i)
            yield from _paths(v, (*prefix, i))


def _set(tree, path, value) -> None:
    node = tree
    for k in path[:-1]:
        node = node[k]
    node[path[-1]] = value


_TREES = {p.name: tomllib.loads(p.read_text()) for p in MISSIONS}
_PATHS = {name: list(_paths(t)) for name, t in _TREES.items()}


@examples(800)
@given(st.sampled_from(sorted(_TREES)), st.data())
def test_load_mission_on_mutated_missions_raises_only_config_error(name, data):
    tree = copy.deepcopy(_TREES[name])
    for _ in range(data.draw(st.integers(1, 3))):
        path = data.draw(st.sampled_from(_PATHS[name]))
        try:
            _set(tree, path, data.draw(_toml_values))
        except (KeyError, IndexError, TypeError):  # an earlier mutation removed the parent
            pass
    try:
        mission_from_dict(tree, base=ROOT / "missions")
    except ConfigError as exc:
        assert str(exc).count("\n") == 0


@examples(500)
@given(path=st.sampled_from(MISSIONS), data=st.data())
def test_load_mission_on_byte_mutated_files_raises_only_config_error(path, data, tmp_path_factory):
    raw = bytearray(path.read_bytes())
    for _ in range(data.draw(st.integers(1, 4))):
        i = data.draw(st.integers(0, len(raw) - 1))
        op = data.draw(st.integers(0, 2))
        if op == 0:
            raw[i] = data.draw(st.integers(0, 255))
        elif op == 1:
            raw[i:i] = data.draw(st.binary(min_size=1, max_size=8))
        else:
            del raw[i : i + data.draw(st.integers(1, 8))]
    from cropduster.config import load_mission

    d = tmp_path_factory.mktemp("m")
    (d / "fields").symlink_to(ROOT / "missions" / "fields")
    f = d / path.name
    f.write_bytes(bytes(raw))
    try:
        load_mission(f)
    except ConfigError as exc:
        assert str(exc).count("\n") == 0


# ---------------------------------------------------------------------------- emulator
@pytest.fixture(scope="module")
def emulator():
    from cropduster_sim.emulator import EmulatorConfig, EmulatorThread

    with EmulatorThread(EmulatorConfig(vehicles=1, base_port=0, speedup=5.0, boot_s=0.0)) as th:
        yield th


def _param_read(s: socket.socket, parser: FrameParser, tx) -> bool:
    """Ask for WPNAV_SPEED over a clean client; True once its PARAM_VALUE arrives (10 s wall)."""
    s.sendall(bytes(mavlink.MAVLink_param_request_read_message(1, 1, b"WPNAV_SPEED", -1).pack(tx)))
    end = time.monotonic() + 10.0
    while time.monotonic() < end:
        try:
            data = s.recv(65536)
        except TimeoutError:
            continue
        if any(m.get_type() == "PARAM_VALUE" and m.param_id == "WPNAV_SPEED" for m in parser.feed(data)):
            return True
    return False


_hostile = st.lists(
    st.one_of(
        st.binary(min_size=1, max_size=4096),
        st.sampled_from([b"\xfe", b"\xfd", b"\xfd\x00\x00", b"\xfe\x09\x00\x00\x00\x00"]).flatmap(
            lambda b: st.integers(1, 20000).map(lambda k: b * k)
        ),
    ),
    min_size=1,
    max_size=6,
).map(b"".join)


@examples(20)
@given(junk=_hostile)
def test_emulator_keeps_answering_a_clean_client_while_another_sends_garbage(emulator, junk):
    addr = emulator.addresses[0]
    with socket.create_connection(addr) as bad, socket.create_connection(addr) as good:
        good.settimeout(0.2)
        bad.sendall(junk)
        assert _param_read(good, FrameParser(new_mavlink(255, 190)), new_mavlink(255, 190))
    assert emulator.emu.errors == []
