"""One-pass forms of the implicit step's right-hand side: a0 (u - S) + f in one sweep over the
grid instead of three numpy passes (each a temporary or a read-modify-write of the whole grid).

The operations and their order are numpy's, without contraction to FMA, so the result is
numpy's to the bit (tests/field/test_field_memory.py checks it).
"""

from __future__ import annotations

import numpy as np
from numba import njit


@njit(cache=True, nogil=True)
def memory_rhs(a0, u, s, f, out):  # pragma: no cover - compiled
    """out = (u - s) * a0 + f, element by element (2-D arrays of one shape, any strides)."""
    rows, cols = out.shape
    for r in range(rows):
        for c in range(cols):
            out[r, c] = (u[r, c] - s[r, c]) * a0 + f[r, c]


@njit(cache=True, nogil=True)
def plain_rhs(a0, u, f, out):  # pragma: no cover - compiled
    """out = u * a0 + f, element by element (2-D arrays of one shape, any strides)."""
    rows, cols = out.shape
    for r in range(rows):
        for c in range(cols):
            out[r, c] = u[r, c] * a0 + f[r, c]


def warm_up() -> None:
    """Compile (or load from numba's cache) both forms now, for whole grids (contiguous) and
    interiors (strided views), not at a live run's first step."""
    whole = np.zeros((2, 2))
    inner = np.zeros((4, 4))[1:-1, 1:-1]
    for a in (whole, inner):
        memory_rhs(1.0, a, whole, a, np.empty((2, 2)))
        plain_rhs(1.0, a, a, np.empty((2, 2)))
