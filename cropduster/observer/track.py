"""One observed vehicle's telemetry on the world's clock: where it was and what its pump output
did, answered at any world time, with the silences in its stream kept as gaps.

Positions (GLOBAL_POSITION_INT) are linear between samples; the pump (SERVO_OUTPUT_RAW of
``vehicles.pump_servo``) holds its last PWM, read as a fraction of SERVOn_MIN..MAX (the
emulator's rule, sim/outputs.py ``Outputs.fraction``). A time is *covered* when samples lie on
both sides of it no further apart than ``gap_s``; elsewhere the position is unknown (NaN) and
the pump taken as off, so no spray is invented for a silence. Every run of model steps the
world took at uncovered times (after the first sample) is one Gap of the world's record: a
cut link (samples far apart) and a late stream (the world went on without it) alike. The tank
follows the mission's payload (sim/world.py sizes the emulator's tank the same way) and a
ground crew refills it once the vehicle has stood disarmed within 3 m of its home (or of the
mission's tender, `refill.station_m`) for ``vehicles.refill_s``.
"""

from __future__ import annotations

import bisect
import math
from dataclasses import dataclass, field

__all__ = ["Gap", "PumpRange", "Track"]

HOME_RADIUS_M = 3.0  # the emulator's ground crew refills within this of the start point
EPS_S = 1e-6  # the world's step times are sums of dt: a sample "at" a step is within this
MIN_SILENT_WALL_S = 1.0  # a loaded 2-core machine stalls a process for a few tenths now and then


@dataclass(frozen=True)
class PumpRange:
    """The pump output's PWM range (SERVOn_MIN..MAX, microseconds) and its function number."""

    channel: int
    min_us: float
    max_us: float
    function: int

    def fraction(self, pwm_us: float) -> float:
        """Where ``pwm_us`` is within MIN..MAX, clamped to 0..1 (sim/outputs.py's rule)."""
        span = max(self.max_us - self.min_us, 1.0)
        return min(1.0, max(0.0, (pwm_us - self.min_us) / span))


@dataclass
class Gap:
    """A silence in one vehicle's telemetry: world seconds ``from_s`` (last sample before) to
    ``to_s`` (first sample after; None while it lasts)."""

    sysid: int
    from_s: float
    to_s: float | None = None

    def as_dict(self) -> dict[str, float | int | None]:
        """The JSON form written to summary.json."""
        return {
            "sysid": self.sysid,
            "from_s": self.from_s,
            "to_s": self.to_s,
            "length_s": None if self.to_s is None else self.to_s - self.from_s,
        }


@dataclass
class Track:
    """Samples of one vehicle (world seconds), its pump range, tank and gaps."""

    sysid: int
    pump: PumpRange
    gap_s: float
    payload: float  # model amount a full tank sprays
    refill_s: float
    t: list[float] = field(default_factory=list)  # position sample times
    xy: list[tuple[float, float]] = field(default_factory=list)
    pump_t: list[float] = field(default_factory=list)
    pump_pwm: list[float] = field(default_factory=list)
    armed: bool = False
    gaps: list[Gap] = field(default_factory=list)
    home: tuple[float, float] | None = None
    station: tuple[float, float] | None = None  # the crew's tender (refill.station_m); None: home
    left: float = math.nan  # model amount left in the tank
    heard_wall: float = -math.inf  # monotonic wall time of the last position heard
    _down_since: float | None = None

    def __post_init__(self) -> None:
        self.left = self.payload

    # ------------------------------------------------------------------ input
    def add_position(self, t_s: float, x_m: float, y_m: float, wall_s: float = -math.inf) -> None:
        """A GLOBAL_POSITION_INT at world time ``t_s``, heard at wall time ``wall_s`` (older than
        the last one: dropped)."""
        if self.t and t_s <= self.t[-1]:
            return
        self.heard_wall = wall_s
        self.t.append(t_s)
        self.xy.append((x_m, y_m))
        if self.home is None and not self.armed:
            self.home = (x_m, y_m)

    def add_pump(self, t_s: float, pwm_us: float) -> None:
        """The pump output's PWM from a SERVO_OUTPUT_RAW at world time ``t_s``."""
        if self.pump_t and t_s < self.pump_t[-1]:
            return
        self.pump_t.append(t_s)
        self.pump_pwm.append(float(pwm_us))

    def stepped(self, t_s: float) -> None:
        """The world took a model step ending at t_s: an uncovered one (after the first sample)
        opens a gap from the last sample before it, a covered one closes the open gap."""
        if not self.t or t_s < self.t[0]:
            return
        open_gap = self.gaps[-1] if self.gaps and self.gaps[-1].to_s is None else None
        if self.covered(t_s):
            if open_gap is not None:
                open_gap.to_s = t_s
        elif open_gap is None:
            k = bisect.bisect_right(self.t, t_s)
            self.gaps.append(Gap(self.sysid, self.t[k - 1]))

    # ------------------------------------------------------------------ queries
    @property
    def latest_s(self) -> float | None:
        """World time up to which this vehicle's position and pump are both known."""
        if not self.t:
            return None
        return min(self.t[-1], self.pump_t[-1]) if self.pump_t else self.t[-1]

    def silent(self, now_wall: float, speedup: float) -> bool:
        """Nothing heard for more than gap_s of vehicle time (gap_s / speedup wall seconds, at
        least MIN_SILENT_WALL_S: a busy machine's stalls are not silences) before wall time
        now_wall, or nothing yet."""
        return not self.t or now_wall - self.heard_wall > max(self.gap_s / speedup, MIN_SILENT_WALL_S)

    def covered(self, t_s: float) -> bool:
        """Samples on both sides of t_s (or at it), no further apart than gap_s."""
        t = self.t
        if not t or t_s < t[0] - EPS_S or t_s > t[-1] + EPS_S:
            return False
        k = min(bisect.bisect_left(t, t_s - EPS_S), len(t) - 1)
        return abs(t[k] - t_s) <= EPS_S or t[k] - t[k - 1] <= self.gap_s

    def position_at(self, t_s: float) -> tuple[float, float]:
        """Where the vehicle was at world time t_s: linear between samples, the first sample
        before them, the last for up to gap_s after them, (NaN, NaN) inside a gap or later."""
        t = self.t
        if not t:
            return math.nan, math.nan
        k = bisect.bisect_right(t, t_s)
        if k == 0:
            return self.xy[0]
        if k == len(t):
            return self.xy[-1] if t_s - t[-1] <= self.gap_s else (math.nan, math.nan)
        t0, t1 = t[k - 1], t[k]
        if t1 - t0 > self.gap_s:
            return math.nan, math.nan
        w = (t_s - t0) / (t1 - t0)
        (x0, y0), (x1, y1) = self.xy[k - 1], self.xy[k]
        return x0 + w * (x1 - x0), y0 + w * (y1 - y0)

    def pump_at(self, t_s: float) -> float:
        """The pump output's fraction (0..1) at world time t_s: the last PWM heard at or before
        it where t_s is covered; 0 elsewhere, before the first PWM, or with the tank dry."""
        if self.left <= 0.0 or not self.covered(t_s):
            return 0.0
        k = bisect.bisect_right(self.pump_t, t_s)
        return 0.0 if k == 0 else self.pump.fraction(self.pump_pwm[k - 1])

    # ------------------------------------------------------------------ tank
    def spend(self, fraction: float, max_rate: float, dt_model: float) -> None:
        """The tank after ``fraction`` of full flow for one model step of length dt_model."""
        if fraction > 0.0 and self.left > 0.0:
            self.left = max(0.0, self.left - fraction * max_rate * dt_model)

    def crew(self, t_s: float) -> bool:
        """The ground crew's refill: True when the tank was filled at world time t_s."""
        x, y = self.position_at(t_s)
        home = self.station or self.home
        near = (
            home is not None and not math.isnan(x) and math.hypot(x - home[0], y - home[1]) <= HOME_RADIUS_M
        )
        if self.armed or not near or self.left >= self.payload:
            self._down_since = None
            return False
        if self._down_since is None:
            self._down_since = t_s
        elif t_s - self._down_since >= self.refill_s:
            self.left = self.payload
            self._down_since = None
            return True
        return False
