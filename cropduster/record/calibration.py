"""The pump's flow calibration: the user's measured (PWM us, L/min) pairs, checked monotone, and
the two directions between them (PWM -> L/min for the as-applied map and the emulator's pump,
L/min -> PWM for a law that asks for a flow and the link's pump level), both piecewise linear
between the measured pairs."""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass

import numpy as np

from cropduster.errors import ConfigError

__all__ = ["FlowCalibration", "PWM_RANGE_US"]

PWM_RANGE_US = (500.0, 2500.0)  # what an autopilot output can be set to (as plan.pwm_off/full)


def _pair(key: str, i: int, item: object) -> tuple[float, float]:
    """One (pwm_us, l_min) pair as floats, or a ConfigError naming it."""
    where = f"{key}[{i}]"
    if not isinstance(item, Sequence) or isinstance(item, str) or len(item) != 2:
        raise ConfigError(where, item, "must be a pair [pwm_us, l_min]")
    pwm, flow = item
    if (
        isinstance(pwm, bool)
        or isinstance(flow, bool)
        or not all(isinstance(v, int | float) for v in (pwm, flow))
    ):
        raise ConfigError(where, list(item), "must be two numbers [pwm_us, l_min]")
    pwm, flow = float(pwm), float(flow)
    if not (math.isfinite(pwm) and PWM_RANGE_US[0] <= pwm <= PWM_RANGE_US[1]):
        raise ConfigError(where, list(item), f"PWM must be in [{PWM_RANGE_US[0]:g}, {PWM_RANGE_US[1]:g}] us")
    if not (math.isfinite(flow) and flow >= 0.0):
        raise ConfigError(where, list(item), "flow must be a finite number of L/min >= 0")
    return pwm, flow


@dataclass(frozen=True)
class FlowCalibration:
    """Measured pump flow (L/min) at output PWMs (us), both strictly increasing.

    Between pairs the flow is linear in PWM; below the lowest pair the pump is off (0 L/min: a
    dead band is written as its last zero-flow pair, e.g. (1100, 0)); above the highest it
    delivers the highest measured flow (the pump saturates). SI: ``m3_s`` gives m^3/s.
    """

    pwm_us: tuple[float, ...]
    l_min: tuple[float, ...]
    key: str = "vehicles.flow_calibration"

    def __post_init__(self) -> None:
        """Check every pair and that both columns increase; store them as floats."""
        pairs = [_pair(self.key, i, pf) for i, pf in enumerate(zip(self.pwm_us, self.l_min, strict=True))]
        if len(pairs) < 2:
            raise ConfigError(self.key, [list(p) for p in pairs], "needs at least 2 pairs [pwm_us, l_min]")
        for i in range(1, len(pairs)):
            (p0, f0), (p1, f1) = pairs[i - 1], pairs[i]
            if p1 <= p0 or f1 <= f0:
                what = "PWM" if p1 <= p0 else "flow"
                raise ConfigError(
                    f"{self.key}[{i}]",
                    [_num(p1), _num(f1)],
                    f"not monotone: {what} must increase past pair [{i - 1}] = [{_num(p0)}, {_num(f0)}]",
                )
        object.__setattr__(self, "pwm_us", tuple(p for p, _ in pairs))
        object.__setattr__(self, "l_min", tuple(f for _, f in pairs))

    @classmethod
    def from_pairs(cls, pairs: Iterable[object], key: str = "vehicles.flow_calibration") -> FlowCalibration:
        """From a mission's list of [pwm_us, l_min] pairs (each checked, named by its index)."""
        if isinstance(pairs, str | bytes) or not isinstance(pairs, Iterable):
            raise ConfigError(key, pairs, "must be a list of [pwm_us, l_min] pairs")
        checked = [_pair(key, i, item) for i, item in enumerate(pairs)]
        return cls(tuple(p for p, _ in checked), tuple(f for _, f in checked), key)

    @property
    def max_l_min(self) -> float:
        """The highest measured flow (what the pump delivers at or above the last PWM)."""
        return self.l_min[-1]

    def flow_l_min(self, pwm_us: float | np.ndarray) -> np.ndarray:
        """Output PWM (us) -> flow (L/min); arrays elementwise. 0 below the table, clamped above."""
        pwm = np.asarray(pwm_us, dtype=float)
        flow: np.ndarray = np.where(pwm < self.pwm_us[0], 0.0, np.interp(pwm, self.pwm_us, self.l_min))
        return flow

    def flow_m3_s(self, pwm_us: float | np.ndarray) -> np.ndarray:
        """Output PWM (us) -> flow in SI units (m^3/s)."""
        m3_s: np.ndarray = self.flow_l_min(pwm_us) / 60_000.0
        return m3_s

    def pwm_for(self, l_min: float) -> float:
        """Flow (L/min) -> the PWM (us) that gives it; a flow outside the table is refused."""
        f = float(l_min)
        if not (math.isfinite(f) and self.l_min[0] <= f <= self.l_min[-1]):
            raise ConfigError(
                "flow_l_min",
                l_min,
                f"outside the calibration's range [{_num(self.l_min[0])}, {_num(self.l_min[-1])}] L/min",
            )
        return float(np.interp(f, self.l_min, self.pwm_us))

    def pwm_for_level(self, level: float, off_us: float) -> float:
        """The PWM (us) for a pump level, 0..1 of the highest measured flow: the table inverted
        at level x max_l_min; `off_us` (the output's off PWM) at 0, and for a flow below the
        lowest measured one (the pump gives no less than that: it is sent off, never more)."""
        lvl = float(level)
        if not (math.isfinite(lvl) and 0.0 <= lvl <= 1.0):
            raise ValueError(f"pump level = {level!r}: must be in [0, 1]")
        flow = lvl * self.max_l_min
        if lvl == 0.0 or flow < self.l_min[0]:
            return float(off_us)
        return self.pwm_for(flow)


def _num(v: float) -> float | int:
    """A number as written: 1500.0 -> 1500, 1.25 stays."""
    return int(v) if float(v).is_integer() else v
