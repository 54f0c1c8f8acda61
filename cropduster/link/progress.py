"""The progress watchdog of a GUIDED link: ArduCopter ignores a target outside an enabled fence
without a word (the copter stays put), and other modes ignore every target, so a drone far from
its target that has not moved over a window is flagged (docs/autopilot-notes.md#fence). "Moved"
is the farthest it got from where the window began: a drone that overshoots its target and comes
back within one window has moved, though it ends the window where it began it."""

from __future__ import annotations

import math

Vec3 = tuple[float, float, float]


class ProgressWatch:
    """Judges one drone's progress toward its target over windows of ``window_s`` vehicle
    seconds. A drone trailing a moving target is moving, so it is fine; ``reset`` (a new
    ``hold``, or nothing to watch) starts a new window."""

    def __init__(
        self, window_s: float, min_progress_m: float, arrive_radius_m: float, speedup: float
    ) -> None:
        self.window_s = window_s
        self.min_progress_m = min_progress_m
        self.arrive_radius_m = arrive_radius_m
        self.speedup = speedup
        self.start: tuple[float, Vec3] | None = None  # (wall time, position) of the window
        self.far_m = 0.0  # the farthest the drone got from the window's start position

    def reset(self) -> None:
        """Forget the window: the next check starts a new one."""
        self.start = None
        self.far_m = 0.0

    def check(self, pos: Vec3, target: Vec3, mode: str, now: float) -> tuple[bool, str] | None:
        """A verdict (ok, why) when one is due at wall time ``now``, else None."""
        d = math.dist(pos, target)
        if d <= self.arrive_radius_m or self.start is None:
            self.start, self.far_m = (now, pos), 0.0
            return (True, "at target") if d <= self.arrive_radius_m else None
        t0, p0 = self.start
        self.far_m = max(self.far_m, math.dist(pos, p0))
        if (now - t0) * self.speedup < self.window_s:
            return None
        moved = self.far_m
        ok = moved >= self.min_progress_m and mode == "GUIDED"
        self.start, self.far_m = (now, pos), 0.0
        return ok, (f"moved {moved:.1f} m in {self.window_s:g} s with the target {d:.1f} m away, mode {mode}")
