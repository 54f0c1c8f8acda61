"""dumps_toml (tomli-w) round-trips through the standard library's reader (tomllib)."""

from __future__ import annotations

import math
import tomllib

import pytest
from hypothesis import given
from hypothesis import strategies as st

from cropduster.config import dumps_toml
from cropduster.config.frozen import FrozenMapping

scalars = st.booleans() | st.integers(-(2**63), 2**63 - 1) | st.text(max_size=12) | st.floats(allow_nan=False)
keys = st.text(max_size=8)
trees = st.recursive(
    st.dictionaries(keys, scalars | st.lists(scalars, max_size=4), max_size=4),
    lambda inner: st.dictionaries(keys, inner | st.lists(inner, min_size=1, max_size=3), max_size=4),
    max_leaves=12,
)


@given(trees)
def test_any_tree_loads_back_equal(tree: dict) -> None:
    assert tomllib.loads(dumps_toml(tree)) == tree


def test_mission_shapes_and_special_floats() -> None:
    tree = FrozenMapping(
        {
            "name": 'quote " and \\ and é\n',
            "seed": 7,
            "on": False,
            "model": FrozenMapping(
                {"alpha": 0.7, "big": 1e300, "zero": -0.0, "inf": -math.inf, "grid": (16, 16)}
            ),
            "sources": (
                FrozenMapping({"rate": "20*exp(-t)", "at": (0.5, 0.5)}),
                FrozenMapping({"rate": 3.0, "at": (0.2, 0.8)}),
            ),
            "empty": FrozenMapping({}),
            "odd key.with dots": 1,
            "nan": math.nan,
        }
    )
    back = tomllib.loads(dumps_toml(tree))
    assert math.isnan(back.pop("nan"))
    assert math.copysign(1.0, back["model"]["zero"]) == -1.0
    assert back == {
        "name": 'quote " and \\ and é\n',
        "seed": 7,
        "on": False,
        "model": {"alpha": 0.7, "big": 1e300, "zero": -0.0, "inf": -math.inf, "grid": [16, 16]},
        "sources": [{"rate": "20*exp(-t)", "at": [0.5, 0.5]}, {"rate": 3.0, "at": [0.2, 0.8]}],
        "empty": {},
        "odd key.with dots": 1,
    }


def test_a_value_toml_cannot_hold_is_a_type_error() -> None:
    with pytest.raises(TypeError):
        dumps_toml({"a": None})
