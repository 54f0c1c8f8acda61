"""Safe arithmetic expressions of one variable (source rates like "20*exp(-t)").

The text is parsed with `ast` and checked against a whitelist of nodes, names and functions, then
evaluated by walking the tree in floating point. Nothing is ever passed to eval/exec/compile, so
"__import__('os')" or attribute access is rejected before anything runs.

Why not a library (measured in bench/expr.py):
- simpleeval checks only while it evaluates, so a bad rate would pass the mission loader and fail
  mid-run; out of the box it accepts 8 of the 25 texts tests/config/test_expr.py rejects (t.real, t % 2,
  1 if t else 2, t < 1, 'abc', True + t, 1j*t, a bare function name) and reports wrong argument
  counts as raw TypeErrors ("'float' object is not iterable" for min(t)). Keeping it safe would
  mean keeping `_check` below and replacing only the 15-line `_eval`, at about the same speed
  (7.7-26 us against 12-25 us a call on this loaded 2-core machine).
- numexpr is faster once compiled (3.6-4.2 us a call), but it parses the text with Python's eval
  against its own namespace (what this module promises never to do), follows numpy's rules
  (1/0 -> inf, log(0) -> -inf, no error naming t), and has no min/max of scalars.
- A rate is evaluated once per source per model step, and a step costs ~800-1250 us (64^2 grid,
  fast history), so the evaluator is about 1 % of a step: speed does not decide it.
"""

from __future__ import annotations

import ast
import math
from collections.abc import Callable
from dataclasses import dataclass, field

from cropduster.errors import CropdusterError

MAX_LENGTH = 500
MAX_DEPTH = 60

FUNCTIONS: dict[str, tuple[Callable[..., float], int, int]] = {
    # name: (function, min args, max args)
    "exp": (math.exp, 1, 1),
    "sin": (math.sin, 1, 1),
    "cos": (math.cos, 1, 1),
    "sqrt": (math.sqrt, 1, 1),
    "log": (math.log, 1, 1),
    "abs": (abs, 1, 1),
    "min": (min, 2, 16),
    "max": (max, 2, 16),
}
CONSTANTS: dict[str, float] = {"pi": math.pi, "e": math.e}

_BINOPS: dict[type, Callable[[float, float], float]] = {
    ast.Add: lambda a, b: a + b,
    ast.Sub: lambda a, b: a - b,
    ast.Mult: lambda a, b: a * b,
    ast.Div: lambda a, b: a / b,
    ast.Pow: lambda a, b: a**b,
}
_UNARY: dict[type, Callable[[float], float]] = {ast.UAdd: lambda a: a, ast.USub: lambda a: -a}


class ExpressionError(CropdusterError, ValueError):
    """An expression is not in the allowed grammar, or cannot be evaluated at some value."""


def _check(node: ast.AST, variables: frozenset[str], depth: int = 0) -> None:
    """Reject anything outside the whitelist (raises ExpressionError naming the construct)."""
    if depth > MAX_DEPTH:
        raise ExpressionError("expression nested too deeply")
    if isinstance(node, ast.Expression):
        _check(node.body, variables, depth + 1)
    elif isinstance(node, ast.Constant):
        if isinstance(node.value, bool) or not isinstance(node.value, int | float):
            raise ExpressionError(f"constant {node.value!r} is not a real number")
        if isinstance(node.value, int) and abs(node.value) > 2**1023:
            raise ExpressionError(f"constant {str(node.value)[:20]}... is too large for a float")
    elif isinstance(node, ast.Name):
        if node.id not in variables and node.id not in CONSTANTS:
            allowed = sorted(variables | CONSTANTS.keys())
            raise ExpressionError(f"unknown name {node.id!r} (allowed: {', '.join(allowed)})")
    elif isinstance(node, ast.BinOp):
        if type(node.op) not in _BINOPS:
            raise ExpressionError(f"operator {type(node.op).__name__} is not allowed")
        _check(node.left, variables, depth + 1)
        _check(node.right, variables, depth + 1)
    elif isinstance(node, ast.UnaryOp):
        if type(node.op) not in _UNARY:
            raise ExpressionError(f"operator {type(node.op).__name__} is not allowed")
        _check(node.operand, variables, depth + 1)
    elif isinstance(node, ast.Call):
        if not isinstance(node.func, ast.Name) or node.func.id not in FUNCTIONS:
            name = node.func.id if isinstance(node.func, ast.Name) else ast.unparse(node.func)
            raise ExpressionError(
                f"function {name!r} is not allowed (allowed: {', '.join(sorted(FUNCTIONS))})"
            )
        if node.keywords:
            raise ExpressionError(f"{node.func.id}() takes no keyword arguments")
        _, lo, hi = FUNCTIONS[node.func.id]
        if not lo <= len(node.args) <= hi:
            raise ExpressionError(f"{node.func.id}() takes {lo}..{hi} arguments")
        for arg in node.args:
            if isinstance(arg, ast.Starred):
                raise ExpressionError("starred arguments are not allowed")
            _check(arg, variables, depth + 1)
    else:
        raise ExpressionError(f"{type(node).__name__} is not allowed in an expression")


def _eval(node: ast.AST, env: dict[str, float]) -> float:
    """Evaluate a checked node in floating point, the variables from `env`."""
    if isinstance(node, ast.Expression):
        return _eval(node.body, env)
    if isinstance(node, ast.Constant):
        if not isinstance(node.value, int | float):  # _check admits only numeric constants
            raise ExpressionError(f"constant {node.value!r} is not a number")
        return float(node.value)
    if isinstance(node, ast.Name):
        return env[node.id] if node.id in env else CONSTANTS[node.id]
    if isinstance(node, ast.BinOp):
        return _BINOPS[type(node.op)](_eval(node.left, env), _eval(node.right, env))
    if isinstance(node, ast.UnaryOp):
        return _UNARY[type(node.op)](_eval(node.operand, env))
    if isinstance(node, ast.Call):
        fn = FUNCTIONS[node.func.id][0]  # type: ignore[attr-defined]
        return float(fn(*(_eval(a, env) for a in node.args)))
    raise ExpressionError(f"{type(node).__name__} is not allowed")  # unreachable after _check


@dataclass(frozen=True)
class Expression:
    """A checked expression; call it with the variable values, e.g. `Expression("2*t")(t=0.5)`."""

    text: str
    variables: tuple[str, ...] = ("t",)
    _tree: ast.Expression = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        if not isinstance(self.text, str) or not self.text.strip():
            raise ExpressionError("expression must be a non-empty string")
        if len(self.text) > MAX_LENGTH:
            raise ExpressionError(f"expression longer than {MAX_LENGTH} characters")
        try:
            tree = ast.parse(self.text.strip(), mode="eval")
        except SyntaxError as exc:
            raise ExpressionError(f"syntax error: {exc.msg}") from None
        except (ValueError, UnicodeError, RecursionError, MemoryError) as exc:  # NUL, surrogates
            raise ExpressionError(f"not parseable: {type(exc).__name__}") from None
        _check(tree, frozenset(self.variables))
        object.__setattr__(self, "_tree", tree)

    def __call__(self, *args: float, **kwargs: float) -> float:
        """Evaluate in floating point; math errors (overflow, domain, 1/0) raise ExpressionError."""
        env = dict(zip(self.variables, (float(a) for a in args), strict=False))
        env.update({k: float(v) for k, v in kwargs.items()})
        missing = [v for v in self.variables if v not in env]
        if missing:
            raise ExpressionError(f"missing value for {', '.join(missing)}")
        try:
            value = _eval(self._tree, env)
        except (OverflowError, ZeroDivisionError, ValueError, TypeError) as exc:
            point = ", ".join(f"{k}={v:g}" for k, v in env.items())
            raise ExpressionError(f"cannot evaluate at {point}: {exc}") from None
        if isinstance(value, complex):  # a negative number to a fractional power
            raise ExpressionError(f"complex value at {env}")
        return value


def parse_expression(text: str, variables: tuple[str, ...] = ("t",)) -> Expression:
    """Parse and check `text`; raises ExpressionError on anything outside the whitelist."""
    return Expression(text, variables)
