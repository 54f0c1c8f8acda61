"""The safe expression parser: agrees with `math`, rejects everything outside its whitelist."""

from __future__ import annotations

import math

import pytest

from cropduster.config.expr import Expression, ExpressionError, parse_expression

CASES = [
    ("20*exp(-t)", lambda t: 20 * math.exp(-t)),
    ("2 + 3*t - t**2/4", lambda t: 2 + 3 * t - t**2 / 4),
    ("-t + +t - -1", lambda t: 1.0),
    (
        "sin(pi*t)**2 + cos(pi*t)**2",
        lambda t: math.sin(math.pi * t) ** 2 + math.cos(math.pi * t) ** 2,
    ),
    ("sqrt(1 + t) * log(2 + t)", lambda t: math.sqrt(1 + t) * math.log(2 + t)),
    (
        "abs(sin(3*t)) + min(t, 1) + max(t, 2, 0.5)",
        lambda t: abs(math.sin(3 * t)) + min(t, 1) + max(t, 2, 0.5),
    ),
    ("e**(-t/2) * 5e-1", lambda t: math.e ** (-t / 2) * 0.5),
    ("2**3**t", lambda t: 2**3**t),  # ** is right-associative, as in Python
    ("(1 + t) ** -1.5", lambda t: (1 + t) ** -1.5),
]


@pytest.mark.parametrize("text,truth", CASES)
def test_agrees_with_math(text, truth):
    expr = parse_expression(text)
    for t in (0.0, 0.1, 0.37, 1.0, 2.5, 6.0):
        assert expr(t) == pytest.approx(truth(t), rel=1e-14, abs=1e-14)
        assert expr(t=t) == expr(t)


@pytest.mark.parametrize(
    "text",
    [
        "__import__('os')",
        "__import__('os').system('echo pwned')",
        "t.__class__",
        "().__class__.__bases__[0].__subclasses__()",
        "open('/etc/passwd')",
        "eval('1')",
        "exp",  # a function name used as a value
        "x + 1",  # unknown variable
        "[t]",
        "'abc'",
        "lambda: 1",
        "1 if t else 2",
        "t < 1",
        "t % 2",
        "t // 2",
        "exp(t, 2)",
        "min(t)",
        "exp(x=t)",
        "True + t",
        "1j * t",
        "(t := 3)",
        "",
        "   ",
        "t +",
        "exp(*[t])",
    ],
)
def test_rejects_outside_whitelist(text):
    with pytest.raises(ExpressionError):
        Expression(text)


def test_rejected_code_never_runs(tmp_path):
    marker = tmp_path / "ran"
    with pytest.raises(ExpressionError):
        Expression(f"__import__('pathlib').Path({str(marker)!r}).touch()")
    assert not marker.exists()


@pytest.mark.parametrize(
    "text,t",
    [
        ("log(t)", 0.0),
        ("1/t", 0.0),
        ("sqrt(t - 1)", 0.0),
        ("exp(t)", 1000.0),
        ("10.0**t", 400.0),
        ("(t - 1)**0.5", 0.0),
    ],
)
def test_math_errors_are_expression_errors(text, t):
    with pytest.raises(ExpressionError, match="cannot evaluate|complex"):
        Expression(text)(t)


def test_error_is_a_value_error_and_needs_variables():
    assert issubclass(ExpressionError, ValueError)
    with pytest.raises(ExpressionError, match="missing"):
        Expression("2*t")()
    with pytest.raises(ExpressionError):
        Expression("t" + "+t" * 400)  # longer than the limit
    two = Expression("x*y + t", ("x", "y", "t"))
    assert two(2.0, 3.0, 1.0) == 7.0
