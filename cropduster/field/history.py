"""The fractional memory of the L1 scheme for the Caputo derivative of order alpha in (0, 1).

L1: D^a u(t_n) ~ a0 * sum_{j=0}^{n-1} b_j (u^{n-j} - u^{n-j-1}), b_j = (j+1)^(1-a) - j^(1-a),
a0 = tau^(-a) / Gamma(2-a). The step keeps the j = 0 term implicit; a History object owns the
rest, S_n = sum_{j>=1} b_j d^{n-j} with d^k = u^k - u^{k-1}:

Both implement the `History` protocol and are registered by name in HISTORIES ("exact",
"fast"), which is how FieldModel(history=...) and a mission's `model.history` choose one:

* ExactL1History stores every d^k: O(n) work and memory per step (the reference).
* FastL1History writes b_j through its integral, b_j = (1-a) tau^(a-1) * int over interval
  n-j of (t_n - s)^(-a) ds, and replaces the kernel on [tau, T] by a sum of exponentials;
  each exponential's share H_i then updates recursively from the last difference alone:
  H_i(n+1) = e^(-s_i tau) H_i(n) + d^n e^(-s_i tau) (1 - e^(-s_i tau)) / s_i.
  O(N_exp) work and memory per node per step, flat over the run. The one update + sum is a
  fused, parallel numba kernel (one pass over memory instead of three numpy passes).
"""

from __future__ import annotations

import math
import warnings
from typing import ClassVar, Protocol

import numpy as np
from numba import njit, prange

from .soe import SumOfExponentials, power_kernel_soe


def l1_weights(n: int, alpha: float) -> np.ndarray:
    """b_j = (j+1)^(1-alpha) - j^(1-alpha), j = 0..n-1."""
    j = np.arange(n + 1, dtype=float)
    p = j ** (1.0 - alpha)
    return p[1:] - p[:-1]


class History(Protocol):
    """The L1 memory term S_n of an implicit step: `sum()` for the coming step, `push(d)` the
    step's difference u^n - u^(n-1) once it is taken."""

    name: ClassVar[str]

    def __init__(
        self, alpha: float, dt: float, shape: tuple[int, ...], *, tolerance: float, horizon: float
    ) -> None: ...

    def sum(self) -> np.ndarray:
        """The memory term S_n the newest difference is weighed against (unknowns' shape)."""

    def push(self, d: np.ndarray) -> None:
        """Take one step's difference u_new - u_old into the memory."""

    def push_change(self, new: np.ndarray, old: np.ndarray) -> None:
        """push(new - old) for arrays of the unknowns' shape, without the temporary where it can."""

    @property
    def nbytes(self) -> int:
        """Bytes the memory holds (for the mission's memory limit)."""

    @classmethod
    def words(cls, nodes: int, *, dt: float, steps: int, tolerance: float, horizon: float | None) -> int:
        """About how many float64 words the history holds on `nodes` unknowns (estimate_nbytes)."""
        ...


HISTORIES: dict[str, type[History]] = {}


def register_history(cls: type[History]) -> type[History]:
    """Class decorator: make a History choosable by its `name`."""
    HISTORIES[cls.name] = cls
    return cls


@register_history
class ExactL1History:
    """Full L1 history: keeps every difference d^k (memory grows with the step count)."""

    name: ClassVar[str] = "exact"

    def __init__(
        self, alpha: float, dt: float, shape: tuple[int, ...], *, tolerance: float = 0.0, horizon: float = 0.0
    ) -> None:
        self.alpha = alpha
        self._shape = shape
        self._diffs = np.zeros((64, int(np.prod(shape))))
        self._count = 0
        self._rev_b = np.empty(0)  # [b_N, ..., b_1], contiguous: BLAS needs unit stride

    def sum(self) -> np.ndarray:
        """S_n for the coming step n = count + 1."""
        n = self._count
        if n == 0:
            return np.zeros(self._shape)
        if len(self._rev_b) < n:
            self._rev_b = np.ascontiguousarray(l1_weights(2 * n, self.alpha)[:0:-1])
        # S = sum_{j=1}^{n} b_j d^{n+1-j}: d^1 pairs with b_n, ..., d^n with b_1
        return (self._rev_b[len(self._rev_b) - n :] @ self._diffs[:n]).reshape(self._shape)

    def push(self, d: np.ndarray) -> None:
        """Append one step's difference (the buffer doubles when full)."""
        if self._count == len(self._diffs):
            grown = np.zeros((2 * len(self._diffs), self._diffs.shape[1]))
            grown[: self._count] = self._diffs
            self._diffs = grown
        self._diffs[self._count] = d.ravel()
        self._count += 1

    def push_change(self, new: np.ndarray, old: np.ndarray) -> None:
        """push(new - old), formed in the store's next row."""
        if self._count == len(self._diffs):
            self.push(new - old)
            return
        np.subtract(new, old, out=self._diffs[self._count].reshape(self._shape))
        self._count += 1

    @property
    def nbytes(self) -> int:
        """Bytes of the stored differences."""
        return self._diffs.nbytes

    @classmethod
    def words(cls, nodes: int, *, dt: float, steps: int, tolerance: float, horizon: float | None) -> int:
        """One difference per step, the store doubled as it grows."""
        return 2 * nodes * max(int(steps), 64)


def _compile_soe_update(parallel: bool):
    """The fused update H_i <- e^(-s_i tau) H_i + gain_i d and sum_i w_i H_i, compiled by numba,
    with d = new - old formed node by node (no temporary: one pass over memory in all).

    Each variant gets its own name: numba's on-disk cache is keyed by it, and two dispatchers
    of one function would load each other's machine code.
    """

    def kernel(h, decay, gain, weights, new, old, out):  # pragma: no cover - compiled
        n, n_exp = h.shape
        for j in prange(n):
            dj = new[j] - old[j]
            acc = 0.0
            for i in range(n_exp):
                v = decay[i] * h[j, i] + gain[i] * dj
                h[j, i] = v
                acc += weights[i] * v
            out[j] = acc

    kernel.__name__ = kernel.__qualname__ = "soe_change_parallel" if parallel else "soe_change_serial"
    # reassociation lets LLVM vectorise the sum over exponentials (order-only change, no NaN tricks)
    return njit(parallel=parallel, cache=True, nogil=True, fastmath={"reassoc", "contract"})(kernel)


# Threads pay off only when the serial pass is long against a thread wake-up. On a busy machine
# (the planner beside the emulator) that wake-up waits for a time slice: measured on 2 cores at
# load 3-4, 129^2 nodes x 40 exponentials took 0.23 ms serial and 6-8 ms parallel, 513^2 took
# 6.6-7.2 ms serial and 12-19 ms parallel. Quiet, parallel wins from about 257^2 (0.8 ms vs 1.4).
# So threads only from 1024^2 nodes, where one serial pass is ~30 ms.
soe_change_parallel = _compile_soe_update(True)
soe_change_serial = _compile_soe_update(False)
_PARALLEL_MIN_NODES = 1 << 20


@register_history
class FastL1History:
    """L1 history by a sum of exponentials at relative tolerance `tolerance` on [dt, horizon]."""

    name: ClassVar[str] = "fast"

    def __init__(
        self, alpha: float, dt: float, shape: tuple[int, ...], *, tolerance: float, horizon: float
    ) -> None:
        tol = tolerance
        self.alpha = alpha
        self.dt = dt
        self._shape = shape
        self.soe: SumOfExponentials = power_kernel_soe(alpha, dt, max(horizon, 4 * dt), tol)
        s = self.soe.exponents
        decay = np.exp(-s * dt)
        self._decay = decay
        self._gain = decay * (-np.expm1(-s * dt)) / s
        self._weights = (1.0 - alpha) * dt ** (alpha - 1.0) * self.soe.weights
        size = int(np.prod(shape))
        self._h = np.zeros((size, len(s)))  # node-major: one node's exponentials are adjacent
        self._sum = np.zeros(size)
        self._kernel = soe_change_parallel if size >= _PARALLEL_MIN_NODES else soe_change_serial
        # compiled (or loaded from numba's cache) now, not at the first step of a live run, for
        # the unknowns as a whole grid (contiguous) and as its interior (a strided view)
        self._kernel(self._h[:1], decay, self._gain, self._weights, np.zeros(1), np.zeros(1), np.zeros(1))
        self._count = 0
        self._warned = False

    def sum(self) -> np.ndarray:
        """The SOE approximation of the memory term, in the unknowns' shape."""
        return self._sum.reshape(self._shape)

    def push(self, d: np.ndarray) -> None:
        """Update the exponentials with one step's difference (warns once past the SOE horizon)."""
        self._note_step()
        d = np.ravel(np.asarray(d, dtype=float))
        self._kernel(self._h, self._decay, self._gain, self._weights, d, np.zeros_like(d), self._sum)

    def _note_step(self) -> None:
        """Count one step; warn once when the run passes the SOE's horizon."""
        self._count += 1
        if not self._warned and (self._count + 1) * self.dt > self.soe.t_max:
            self._warned = True
            warnings.warn(
                f"fast history: t = {self._count * self.dt:.6g} passed the SOE horizon "
                f"{self.soe.t_max:.6g}; the oldest memory is now approximated less accurately "
                "(pass a larger horizon)",
                stacklevel=4,
            )

    def push_change(self, new: np.ndarray, old: np.ndarray) -> None:
        """push(new - old), the difference formed inside the update (warns as push)."""
        self._note_step()
        # ravel is a view of contiguous unknowns (Neumann, Robin); a Dirichlet interior is copied
        self._kernel(self._h, self._decay, self._gain, self._weights, np.ravel(new), np.ravel(old), self._sum)

    @property
    def nbytes(self) -> int:
        """Bytes of the exponentials and the running sum."""
        return self._h.nbytes + self._sum.nbytes

    @classmethod
    def words(cls, nodes: int, *, dt: float, steps: int, tolerance: float, horizon: float | None) -> int:
        """One array per exponential: about 1.1 + 0.6 log10(horizon/dt) per digit of tolerance
        (measured)."""
        hz = max(horizon if horizon is not None else 100_000 * dt, 4 * dt)
        decades = max(math.log10(hz / dt), 1.0)
        digits = max(-math.log10(tolerance), 1.0)
        return nodes * math.ceil(1.2 * (4 + digits * (1.1 + 0.6 * decades)))


def l1_a0(alpha: float, dt: float) -> float:
    """a0 = tau^(-alpha) / Gamma(2 - alpha)."""
    return dt ** (-alpha) / math.gamma(2.0 - alpha)
