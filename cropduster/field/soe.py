"""Sum-of-exponentials (SOE) approximation of the power kernel t^(-alpha) on [t_min, t_max].

t^(-alpha) = 1/Gamma(alpha) * integral over x in R of exp(alpha*x - e^x * t) dx (s = e^x).
The trapezoid rule in x converges geometrically; the many nodes with s*t_max << 1 are then
compressed into a few by Gauss quadrature of their discrete measure (Lanczos / Golub-Welsch),
since e^(-s t) is smooth in s there. The result is checked on a dense grid against the exact
kernel, and refined until the relative error is below the tolerance.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.special import gamma

from cropduster.errors import ConfigError
from cropduster.validate import in_range


@dataclass(frozen=True)
class SumOfExponentials:
    """Kernel approximation t^(-alpha) ~ sum_i weights[i] * exp(-exponents[i] * t), t in [t_min, t_max]."""

    exponents: np.ndarray
    weights: np.ndarray
    alpha: float
    t_min: float
    t_max: float
    max_rel_error: float

    def __len__(self) -> int:
        return len(self.exponents)

    def __call__(self, t: np.ndarray | float) -> np.ndarray:
        t = np.asarray(t, dtype=float)
        return np.exp(-np.multiply.outer(t, self.exponents)) @ self.weights


def _gauss_from_discrete(nodes: np.ndarray, weights: np.ndarray, m: int) -> tuple[np.ndarray, np.ndarray]:
    """m-point Gauss rule of the discrete positive measure sum_k weights[k] delta(s - nodes[k]).

    Lanczos with full reorthogonalisation builds the Jacobi matrix; its eigenvalues are the
    nodes and the squared first eigenvector components times the mass are the weights.
    """
    m = min(m, len(nodes))
    scale = nodes.max()
    a = nodes / scale
    mass = weights.sum()
    q = np.sqrt(weights / mass)
    basis = np.zeros((m, len(nodes)))
    alphas = np.zeros(m)
    betas = np.zeros(max(m - 1, 0))
    basis[0] = q
    for k in range(m):
        v = a * basis[k]
        alphas[k] = basis[k] @ v
        v -= basis[: k + 1].T @ (basis[: k + 1] @ v)
        v -= basis[: k + 1].T @ (basis[: k + 1] @ v)
        if k + 1 < m:
            nrm = np.linalg.norm(v)
            if nrm < 1e-14:
                m = k + 1
                alphas, betas, basis = alphas[:m], betas[: m - 1], basis[:m]
                break
            betas[k] = nrm
            basis[k + 1] = v / nrm
    jac = np.diag(alphas) + np.diag(betas, 1) + np.diag(betas, -1)
    theta, vecs = np.linalg.eigh(jac)
    return theta * scale, mass * vecs[0] ** 2


def check_tolerance(tol: object, key: str = "tolerance") -> float:
    """The SOE's relative tolerance: in (1e-15, 0.1) (FieldModel's and a mission's too)."""
    return in_range(key, tol, 1e-15, 0.1, hi_open=True)


def power_kernel_soe(alpha: float, t_min: float, t_max: float, tol: float = 1e-9) -> SumOfExponentials:
    """Build an SOE for t^(-alpha), 0 < alpha < 1, with max relative error <= tol on [t_min, t_max]."""
    in_range("alpha", alpha, 0.0, 1.0, hi_open=True, what="the SOE kernel's")
    if not 0.0 < t_min < t_max:
        raise ConfigError("t_min, t_max", (t_min, t_max), "need 0 < t_min < t_max")
    check_tolerance(tol)
    g = gamma(alpha)
    t_check = np.geomspace(t_min, t_max, 4000)
    exact = t_check ** (-alpha)
    target = 0.5 * tol
    log_tol = math.log(1.0 / target)
    h = math.pi**2 / (log_tol + 2.0)
    for _refine in range(12):
        x_max = math.log((log_tol + 6.0 + 2.0 * math.log(log_tol)) / t_min)
        x_min = (math.log(target * 0.1 * alpha * g) - alpha * math.log(t_max)) / alpha
        x = np.arange(x_max, x_min - h, -h)[::-1]
        s = np.exp(x)
        w = h * np.exp(alpha * x) / g
        low = s * t_max < 2.0
        best = None
        for m in range(2, 40):
            if low.sum() <= m:
                s_all, w_all = s, w
            else:
                sl, wl = _gauss_from_discrete(s[low], w[low], m)
                s_all, w_all = np.concatenate([sl, s[~low]]), np.concatenate([wl, w[~low]])
            approx = np.exp(-np.multiply.outer(t_check, s_all)) @ w_all
            err = float(np.max(np.abs(approx / exact - 1.0)))
            if err <= target:
                best = (s_all, w_all, err)
                break
            if low.sum() <= m:
                break
        if best is not None:
            order = np.argsort(best[0])
            return SumOfExponentials(best[0][order], best[1][order], alpha, t_min, t_max, max(best[2], 0.0))
        h *= 0.85
    raise RuntimeError(f"SOE for alpha={alpha} on [{t_min}, {t_max}] did not reach tol={tol}")
