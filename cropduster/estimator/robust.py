"""The estimator's defences against readings it must not believe: Huber-gated innovations, a
guarded factorisation, the bound on the estimate, and the default believable reading.

Rule (docs/design.md, the estimator): a reading whose innovation d (reading minus forecast) lies
more than ``k`` forecast standard deviations s from the forecast enters the analysis as
``sign(d) k s`` (Huber's psi: its influence is bounded, its weight is k s / |d|). s combines the
observation error and the forecast's own variance at the reading, so a plume the model has not
yet seen opens the gate as the innovation excess (the process noise) grows, while a single wild
reading moves the analysis by at most k s. The largest *accepted* reading is the forecast plus
the clipped innovation; the estimate is held at or below ``BOUND_FACTOR`` times it.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
from scipy.linalg import LinAlgError, cho_factor

from cropduster.config import Mission

__all__ = [
    "BOUND_FACTOR",
    "HUBER_K",
    "MAX_VALUE_FACTOR",
    "Gate",
    "default_max_value",
    "factorise",
    "forecast_std",
    "huber_gate",
]

log = logging.getLogger(__name__)

HUBER_K = 4.0  # innovations beyond 4 forecast std are clipped (Huber's psi)
BOUND_FACTOR = 4.0  # the estimate never exceeds 4 x the largest accepted reading
MAX_VALUE_FACTOR = 10.0  # default sensors.max_value: 10 x the mission's own density scale


@dataclass(frozen=True)
class Gate:
    """The outcome of gating one batch: the clipped innovations and each reading's weight."""

    d: np.ndarray
    weight: np.ndarray

    @property
    def downweighted(self) -> int:
        """How many readings the gate clipped."""
        return int(np.count_nonzero(self.weight < 1.0))


def forecast_std(g: sp.csr_matrix, p_f: np.ndarray, r: float | np.ndarray) -> np.ndarray:
    """Each reading's forecast std: sqrt(r + (G sqrt(p_f))^2). Taking the control nodes' errors as
    fully correlated bounds G B G^T's diagonal from above (C <= 1, G >= 0), so the gate is wide."""
    return np.sqrt(r + (g @ np.sqrt(np.maximum(p_f, 0.0))) ** 2)


def huber_gate(d: np.ndarray, s: np.ndarray, k: float = HUBER_K) -> Gate:
    """Huber's psi on the innovations: |d| <= k s passes, beyond it is clipped to sign(d) k s.
    A non-finite innovation gets weight 0 (it carries no information)."""
    bound = k * s
    finite = np.isfinite(d)
    safe = np.where(finite, d, 0.0)
    clipped = np.clip(safe, -bound, bound)
    weight = np.where(np.abs(safe) > 0, np.abs(clipped) / np.maximum(np.abs(safe), 1e-300), 1.0)
    return Gate(clipped, np.where(finite, weight, 0.0))


def factorise(a: np.ndarray) -> np.ndarray | None:
    """Upper Cholesky factor of the analysis matrix, or None (logged) when it is not finite or
    not positive definite: the caller then keeps the forecast for this update."""
    if not np.all(np.isfinite(a)):
        log.warning("estimator: analysis matrix not finite; this update keeps the forecast")
        return None
    try:
        c, _ = cho_factor(a, lower=False, overwrite_a=True, check_finite=False)
    except (LinAlgError, ValueError) as exc:
        log.warning("estimator: analysis factorisation failed (%s); this update keeps the forecast", exc)
        return None
    if not np.all(np.isfinite(np.diag(c))):
        log.warning("estimator: analysis factor not finite; this update keeps the forecast")
        return None
    return c


def default_max_value(mission: Mission) -> float | None:
    """A believable ceiling for one reading from the mission's own scales: MAX_VALUE_FACTOR x the
    density the mission's whole forecast pest (its initial density plus every source's rate
    integrated over the run, model units) would reach if it sat on one model-grid cell. None when
    the mission forecasts no pest at all (then nothing bounds a reading)."""
    m = mission.model
    t_end = float(mission.run.t_end_s) / float(mission.field.time_scale_s)
    ts = np.linspace(0.0, t_end, 2001)
    amount = 0.0
    for src in mission.sources:
        rates = np.array([max(float(src.rate(float(t))), 0.0) for t in ts])
        amount += float(np.sum(0.5 * (rates[1:] + rates[:-1]) * np.diff(ts)))
    cell = (float(mission.field.width) / m.nx) * (float(mission.field.height) / m.ny)
    density = max(float(m.initial), amount / cell if cell > 0 else 0.0)
    if not (math.isfinite(density) and density > 0):
        return None
    return max(MAX_VALUE_FACTOR * density, 4.0 * float(mission.sensors.noise_std))
