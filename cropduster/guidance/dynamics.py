"""The drones' virtual dynamics: gains checked once, a team's state, and the paper's first- or
second-order motion toward a goal, exact between limits and clipped at them.

Nothing here knows about the field model, sockets or wall time: positions are arrays in one
consistent length unit, times in one time unit (the caller picks; `simulate` uses metres and
seconds).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache
from typing import Any

import numpy as np
import scipy.linalg

from cropduster.errors import ConfigError
from cropduster.validate import nonneg, positive

__all__ = ["check_gains", "Dynamics", "VehicleState"]


def check_gains(order: Any, kp: Any, kv: Any, *, prefix: str = "") -> tuple[int, float, float]:
    """The dynamics' own parameters, checked here once (Dynamics and a mission's [vehicles] both
    call this): order 1 or 2, kp > 0, kv >= 0, finite. Errors name `prefix` + the parameter
    ("kp", or "vehicles.kp" from a mission)."""
    if isinstance(order, bool) or order not in (1, 2):
        raise ConfigError(f"{prefix}order", order, "must be 1 or 2")
    return int(order), positive(f"{prefix}kp", kp), nonneg(f"{prefix}kv", kv)


@dataclass(frozen=True)
class VehicleState:
    """Positions (n, 2) and velocities (n, 2) of a team, in the caller's units."""

    position: np.ndarray
    velocity: np.ndarray

    @classmethod
    def at_rest(cls, position: np.ndarray) -> VehicleState:
        """The team standing still at these positions (any shape reshaped to (n, 2))."""
        p = np.array(position, dtype=float).reshape(-1, 2)
        return cls(p, np.zeros_like(p))


@lru_cache(maxsize=64)
def _propagator(kp: float, kv: float, dt: float) -> np.ndarray:
    """exp(A dt) for x'' = -kp x - kv x', state (x, v): exact for any kp, kv >= 0."""
    a = np.array([[0.0, 1.0], [-kp, -kv]])
    return scipy.linalg.expm(a * dt)


def _clip_norm(v: np.ndarray, limit: float) -> tuple[np.ndarray, np.ndarray]:
    """Scale rows of v whose Euclidean norm exceeds limit down to it; also return which did."""
    n = np.linalg.norm(v, axis=-1)
    over = n > limit
    if np.any(over):
        v = v.copy()
        v[over] *= (limit / n[over])[:, None]
    return v, over


@dataclass(frozen=True)
class Dynamics:
    """Virtual vehicle dynamics toward a goal p̄ (the paper's eq. for actuator motion).

    order 1: ṗ = −kp (p − p̄)           (kv unused);
    order 2: p̈ = −kp (p − p̄) − kv ṗ.
    Each step first takes the *exact* solution of the linear ODE with the goal held constant
    over the step (matrix exponential), so with no limit active it matches the analytic
    solution to rounding. If that step would exceed max_accel (mean acceleration over the step)
    or max_speed, those vehicles instead take a semi-implicit Euler step whose acceleration
    and then velocity are clipped to the limits, so the limits always hold exactly.
    """

    order: int = 2
    kp: float = 6.0
    kv: float = 1.0
    max_speed: float = math.inf
    max_accel: float = math.inf

    def __post_init__(self) -> None:
        check_gains(self.order, self.kp, self.kv)
        for name in ("max_speed", "max_accel"):
            positive(name, getattr(self, name), allow_inf=True)

    def step(self, state: VehicleState, goal: np.ndarray, dt: float) -> VehicleState:
        """Advance every vehicle by dt toward its goal (rows of goal, same shape as position)."""
        if not dt > 0:
            raise ConfigError("dt", dt, "must be > 0")
        p = state.position
        v = state.velocity
        g = np.broadcast_to(np.asarray(goal, dtype=float), p.shape)
        if self.order == 1:
            decay = math.exp(-self.kp * dt)
            p_new = g + (p - g) * decay
            v_new = (p_new - p) / dt
            v_new, over = _clip_norm(v_new, self.max_speed)
            if np.any(over):
                p_new = p_new.copy()
                p_new[over] = p[over] + v_new[over] * dt
            return VehicleState(p_new, v_new)
        m = _propagator(float(self.kp), float(self.kv), float(dt))
        x = p - g
        x_new = m[0, 0] * x + m[0, 1] * v
        v_new = m[1, 0] * x + m[1, 1] * v
        acc = np.linalg.norm(v_new - v, axis=-1) / dt
        spd = np.linalg.norm(v_new, axis=-1)
        bad = (acc > self.max_accel) | (spd > self.max_speed)
        p_new = g + x_new
        if np.any(bad):
            p_new = p_new.copy()
            v_new = v_new.copy()
            a = -self.kp * (p[bad] - g[bad]) - self.kv * v[bad]
            a, _ = _clip_norm(a, self.max_accel)
            vb = v[bad] + a * dt
            # Projection onto the speed ball is non-expansive, so |Δv| stays <= max_accel·dt
            # whenever the previous speed was within the limit.
            vb, _ = _clip_norm(vb, self.max_speed)
            v_new[bad] = vb
            p_new[bad] = p[bad] + vb * dt
        return VehicleState(p_new, v_new)
