"""Source deposit rates: a safe expression of t (parsed by cropduster.config.expr, never eval) or a
named form (constant, exp_decay, pulse) -> a picklable callable rate(t_model)."""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

from cropduster.config.expr import Expression, ExpressionError
from cropduster.errors import ConfigError
from cropduster.validate import choice, real

RATE_FORMS = ("constant", "exp_decay", "pulse")
_FORM_KEYS = {
    "constant": ("value",),
    "exp_decay": ("amplitude", "decay"),
    "pulse": ("amplitude", "start", "stop"),
}


@dataclass(frozen=True)
class NamedRate:
    """A named rate form (picklable, unlike a closure): constant(value), exp_decay(amplitude,
    decay) = A e^(-decay t), pulse(amplitude, start, stop) = A on [start, stop), else 0."""

    form: str
    args: tuple[float, ...]

    def __call__(self, t: float) -> float:
        if self.form == "constant":
            return self.args[0]
        if self.form == "exp_decay":
            return self.args[0] * math.exp(-self.args[1] * t)
        a, t0, t1 = self.args
        return a if t0 <= t < t1 else 0.0


def rate_function(key: str, spec: Any) -> tuple[str, Callable[[float], float]]:
    """Rate of a source from an expression string or a named form table -> (description, f(t))."""
    if isinstance(spec, str):
        try:
            expr = Expression(spec, ("t",))
        except ExpressionError as exc:
            raise ConfigError(key, spec, str(exc)) from None
        return spec, expr
    if not isinstance(spec, Mapping):
        raise ConfigError(key, spec, "must be an expression of t (string) or a table with 'form'")
    spec = dict(spec)
    form = choice(f"{key}.form", spec.pop("form", None), RATE_FORMS)
    allowed = _FORM_KEYS[form]
    for k in spec:
        if k not in allowed:
            raise ConfigError(
                f"{key}.{k}",
                spec[k],
                f"unknown key for form {form!r} (known: {', '.join(allowed)})",
            )
    vals = {}
    for k in allowed:
        if k not in spec:
            raise ConfigError(f"{key}.{k}", None, f"required for form {form!r}")
        vals[k] = real(f"{key}.{k}", spec[k])
    if form == "constant":
        c = vals["value"]
        return f"{c!r}", NamedRate(form, (c,))
    if form == "exp_decay":
        a, lam = vals["amplitude"], vals["decay"]
        return f"{a!r}*exp(-{lam!r}*t)", NamedRate(form, (a, lam))
    a, t0, t1 = vals["amplitude"], vals["start"], vals["stop"]
    if t1 <= t0:
        raise ConfigError(f"{key}.stop", t1, "must be > start")
    return f"pulse({a!r}, {t0!r}, {t1!r})", NamedRate(form, (a, t0, t1))
