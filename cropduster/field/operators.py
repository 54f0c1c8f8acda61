"""Spatial operators per axis and the 2-D solvers built from them.

Each axis operator A (1-D, per unit diffusivity) acts on that axis's unknowns and carries a
constant boundary term b, so the 2-D operator is L u = (A_x (+) A_y) u + b_x (+) b_y. On the
rectangle every A is diagonalisable once: DST-I (Dirichlet Laplacian), DCT-I (Neumann
Laplacian), or a dense symmetric eigendecomposition (Robin Laplacian, Riesz). A step is then two
transforms per axis; no (nx*ny)^2 matrix is ever formed. A sparse LU of the assembled
Kronecker matrix is the general path (and an independent check of the transforms).
"""

from __future__ import annotations

import numpy as np
import scipy.fft as sfft
import scipy.linalg as sla
import scipy.sparse as sp
import scipy.sparse.linalg as spla
from scipy.special import gamma

from cropduster.errors import ConfigError


def _along(op, a: np.ndarray, axis: int) -> np.ndarray:
    """Apply a matrix-like op (m x m) along one axis of a 2-D array (axis 0 = y, 1 = x)."""
    return op @ a if axis == 0 else (op @ a.T).T


class DirichletLaplacian:
    """d2/dx2 on interior nodes 1..n-1 with rho = value at both ends; DST-I diagonalises it."""

    kind = "dirichlet"

    def __init__(self, n: int, h: float, value: float = 0.0) -> None:
        m = n - 1
        self.size = m
        k = np.arange(1, n)
        self.eigenvalues = -4.0 / h**2 * np.sin(np.pi * k / (2 * n)) ** 2
        self.offset = np.zeros(m)
        self.offset[[0, -1]] += value / h**2
        self.matrix = sp.diags([np.ones(m - 1), -2 * np.ones(m), np.ones(m - 1)], [-1, 0, 1]) / h**2
        self.matrix = sp.csr_matrix(self.matrix)

    def forward(self, a: np.ndarray, axis: int, overwrite: bool = False) -> np.ndarray:
        """The axis's sine transform (DST-I), its eigenbasis (`overwrite`: a may be reused)."""
        return sfft.dst(a, type=1, axis=axis, overwrite_x=overwrite)

    def inverse(self, a: np.ndarray, axis: int, overwrite: bool = False) -> np.ndarray:
        """Back from the sine basis (inverse DST-I; `overwrite`: a may be reused)."""
        return sfft.idst(a, type=1, axis=axis, overwrite_x=overwrite)

    def apply(self, a: np.ndarray, axis: int) -> np.ndarray:
        """The operator applied along `axis` of a."""
        return _along(self.matrix, a, axis)


def robin_matrix(n: int, h: float, c2: float) -> sp.csr_matrix:
    """Ghost-node Laplacian on all n+1 nodes for d(rho)/dn = c1 + c2*rho (second order)."""
    main = -2.0 * np.ones(n + 1)
    main[[0, -1]] += 2.0 * h * c2
    up = np.ones(n)
    lo = np.ones(n)
    up[0] = 2.0
    lo[-1] = 2.0
    return sp.csr_matrix(sp.diags([lo, main, up], [-1, 0, 1]) / h**2)


class NeumannLaplacian:
    """d2/dx2 on all nodes with d(rho)/dn = flux at both ends; DCT-I diagonalises it."""

    kind = "neumann"

    def __init__(self, n: int, h: float, flux: float = 0.0) -> None:
        self.size = n + 1
        k = np.arange(n + 1)
        self.eigenvalues = -4.0 / h**2 * np.sin(np.pi * k / (2 * n)) ** 2
        self.offset = np.zeros(n + 1)
        self.offset[[0, -1]] += 2.0 * flux / h
        self.matrix = robin_matrix(n, h, 0.0)

    def forward(self, a: np.ndarray, axis: int, overwrite: bool = False) -> np.ndarray:
        """The axis's cosine transform (DCT-I), its eigenbasis (`overwrite`: a may be reused)."""
        return sfft.dct(a, type=1, axis=axis, overwrite_x=overwrite)

    def inverse(self, a: np.ndarray, axis: int, overwrite: bool = False) -> np.ndarray:
        """Back from the cosine basis (inverse DCT-I; `overwrite`: a may be reused)."""
        return sfft.idct(a, type=1, axis=axis, overwrite_x=overwrite)

    def apply(self, a: np.ndarray, axis: int) -> np.ndarray:
        """The operator applied along `axis` of a."""
        return _along(self.matrix, a, axis)


class EigenAxis:
    """A 1-D operator A with D A D^-1 symmetric (D diagonal), diagonalised once densely."""

    def __init__(self, matrix, offset: np.ndarray, d: np.ndarray, kind: str) -> None:
        self.kind = kind
        self.matrix = matrix
        self.size = matrix.shape[0]
        self.offset = offset
        dense = matrix.toarray() if sp.issparse(matrix) else np.asarray(matrix)
        sym = (d[:, None] * dense) / d[None, :]
        sym = 0.5 * (sym + sym.T)
        self.eigenvalues, q = sla.eigh(sym)
        self._fwd = np.ascontiguousarray(q.T * d[None, :])  # Q^T D
        self._inv = np.ascontiguousarray(q / d[:, None])  # D^-1 Q

    def forward(self, a: np.ndarray, axis: int, overwrite: bool = False) -> np.ndarray:
        """Into the axis's eigenbasis (Q^T D, dense; a new array whatever `overwrite`)."""
        return _along(self._fwd, a, axis)

    def inverse(self, a: np.ndarray, axis: int, overwrite: bool = False) -> np.ndarray:
        """Back from the eigenbasis (a new array whatever `overwrite`)."""
        return _along(self._inv, a, axis)

    def apply(self, a: np.ndarray, axis: int) -> np.ndarray:
        """The operator applied along `axis` of a."""
        return _along(self.matrix, a, axis)


def robin_laplacian(n: int, h: float, c1: float, c2: float) -> EigenAxis:
    """Robin Laplacian; trapezoid weights W make W A symmetric, so D = W^(1/2)."""
    offset = np.zeros(n + 1)
    offset[[0, -1]] += 2.0 * c1 / h
    w = np.ones(n + 1)
    w[[0, -1]] = 0.5
    return EigenAxis(robin_matrix(n, h, c2), offset, np.sqrt(w), "robin")


def riesz_coefficients(beta: float, m: int) -> np.ndarray:
    """Fractional centred-difference weights g_0..g_{m-1} (Ortigueira 2008), by recurrence."""
    g = np.empty(m)
    g[0] = gamma(beta + 1.0) / gamma(beta / 2.0 + 1.0) ** 2
    for k in range(m - 1):
        g[k + 1] = g[k] * (k - beta / 2.0) / (k + 1.0 + beta / 2.0)
    return g


def riesz_axis(n: int, h: float, beta: float) -> EigenAxis:
    """Riesz derivative of order beta on interior nodes, density zero outside (absorbing walls)."""
    m = n - 1
    mat = -(h ** (-beta)) * sla.toeplitz(riesz_coefficients(beta, m))
    return EigenAxis(mat, np.zeros(m), np.ones(m), "riesz")


class SpectralSolver:
    """Solves (c0 - c1 L) u = r on the unknowns by diagonalising each axis operator."""

    def __init__(self, ax, ay) -> None:
        self.ax, self.ay = ax, ay
        self.lam = ay.eigenvalues[:, None] + ax.eigenvalues[None, :]
        self._denom: np.ndarray | None = None

    def factor(self, c0: float, c1: float) -> None:
        """Prepare solves of (c0 - c1 L) u = r: the eigenvalues' denominators."""
        self._denom = c0 - c1 * self.lam

    def solve(self, r: np.ndarray, overwrite: bool = False) -> np.ndarray:
        """u with (c0 - c1 L) u = r, by the axes' transforms. The transforms after the first
        work in their input's buffer (scipy.fft's overwrite_x: measured 8.5 -> 4.5 ms at 513^2,
        the same bits); the first too when `overwrite` (r is the caller's scratch)."""
        a = self.ay.forward(self.ax.forward(r, 1, overwrite), 0, True)
        a /= self._denom
        return self.ay.inverse(self.ax.inverse(a, 1, True), 0, True)


class SparseLUSolver:
    """General path: sparse LU of the assembled Kronecker matrix (c0 I - c1 (I(x)A_x + A_y(x)I))."""

    def __init__(self, ax, ay) -> None:
        if not (sp.issparse(ax.matrix) and sp.issparse(ay.matrix)):
            raise ConfigError("solver", "sparse", "needs sparse axis operators (the Laplacian, beta = 2)")
        self.ax, self.ay = ax, ay
        self.shape = (ay.size, ax.size)
        self.lap = sp.kron(sp.identity(ay.size), ax.matrix) + sp.kron(ay.matrix, sp.identity(ax.size))
        self._lu = None

    def factor(self, c0: float, c1: float) -> None:
        """Factor (c0 - c1 L) once (sparse LU)."""
        n = self.lap.shape[0]
        self._lu = spla.splu(sp.csc_matrix(c0 * sp.identity(n) - c1 * self.lap))

    def solve(self, r: np.ndarray, overwrite: bool = False) -> np.ndarray:
        """u with (c0 - c1 L) u = r, from the LU factors (r is never changed)."""
        assert self._lu is not None, "factor() first"
        return np.asarray(self._lu.solve(r.ravel())).reshape(self.shape)


SOLVERS: dict[str, type[SpectralSolver] | type[SparseLUSolver]] = {  # FieldModel(solver=name)
    "spectral": SpectralSolver,
    "sparse": SparseLUSolver,
}
