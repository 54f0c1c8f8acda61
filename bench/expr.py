"""Cost of one source-rate evaluation (done once per source per model step): cropduster.config.expr
against simpleeval and numexpr when they are installed (neither is a dependency: see expr.py).

Prints microseconds per call (best of 5 repeats of 20 000 calls) for a few rate shapes.

    python bench/expr.py
"""

from __future__ import annotations

import math
import timeit
from collections.abc import Callable

from cropduster.config.expr import Expression

N = 20000
TEXTS = (
    "20*exp(-t)",
    "2 + 3*t - t**2/4",
    "-1000*exp(-1e6*(t-0.05)**2)",
    "abs(sin(3*t)) + min(t, 1) + max(t, 2, 0.5)",
)
T = 0.37


def per_call_us(fn: Callable[[], object]) -> float:
    return min(timeit.repeat(fn, number=N, repeat=5)) / N * 1e6


def candidates(text: str) -> list[tuple[str, Callable[[], object]]]:
    expr = Expression(text)
    out: list[tuple[str, Callable[[], object]]] = [("cropduster.config.expr", lambda: expr(T))]
    try:
        import simpleeval
    except ImportError:
        simpleeval = None
    if simpleeval is not None:
        fns = {
            "exp": math.exp,
            "sin": math.sin,
            "cos": math.cos,
            "sqrt": math.sqrt,
            "log": math.log,
            "abs": abs,
            "min": min,
            "max": max,
        }
        ev = simpleeval.SimpleEval(functions=fns, names={"pi": math.pi, "e": math.e, "t": T})
        tree = ev.parse(text)
        out.append(("simpleeval (parsed once)", lambda: ev.eval(text, previously_parsed=tree)))
    try:
        import numexpr
        import numpy as np
    except ImportError:
        numexpr = None
    if numexpr is not None and "min(" not in text:  # numexpr has no min/max of scalars
        t = np.float64(T)
        compiled = numexpr.NumExpr(text, signature=[("t", np.float64)])
        out.append(("numexpr.evaluate", lambda: numexpr.evaluate(text, local_dict={"t": t})))
        out.append(("numexpr.NumExpr (compiled)", lambda: compiled(t)))
    return out


def main() -> None:
    for text in TEXTS:
        print(text)
        for name, fn in candidates(text):
            print(f"    {name:28s} {per_call_us(fn):7.2f} us/call")


if __name__ == "__main__":
    main()
