"""What a mission may ask of the machine: field coordinates and model scales that float64 can grid,
a bounded step count and a bounded memory estimate. The last two are limits a user can raise
(``run.max_steps``, ``run.max_memory_mb``); each refusal is one ConfigError naming the keys."""

from __future__ import annotations

import math
from typing import Protocol

from cropduster.errors import ConfigError

MAX_COORD_M = 1e7  # |x|, |y| of any field vertex, metres (10 000 km: a quarter of the Earth)
MODEL_SIZE = (1e-9, 1e9)  # model-unit extent of the field: the grid spacing squared stays normal
DEFAULT_MAX_STEPS = 2_000_000
DEFAULT_MAX_MEMORY_MB = 4096.0


def check_coordinates(key: str, bounds: tuple[float, float, float, float]) -> None:
    """A polygon's vertices lie within MAX_COORD_M of the local origin."""
    if max(abs(b) for b in bounds) > MAX_COORD_M:
        raise ConfigError(
            key,
            tuple(bounds),
            f"vertices must lie within {MAX_COORD_M:g} m of the field's origin (bounds shown)",
        )


class GridParameters(Protocol):
    """What the memory estimate reads of the [model] table (config.specs.ModelSpec has it)."""

    @property
    def alpha(self) -> float:
        """The Caputo order."""

    @property
    def beta(self) -> float:
        """The Riesz order."""

    @property
    def nx(self) -> int:
        """Grid cells along x."""

    @property
    def ny(self) -> int:
        """Grid cells along y."""

    @property
    def dt(self) -> float:
        """The model time step."""

    @property
    def history(self) -> str:
        """The Caputo memory's kind ("exact" or "fast")."""

    @property
    def tolerance(self) -> float:
        """The fast history's tolerance."""


def check_field_scale(scale_m: float, width: float, height: float) -> None:
    """The field's bounding box in model units (width, height: bbox / field.scale_m) is within
    MODEL_SIZE."""
    lo, hi = MODEL_SIZE
    for name, size in (("wide", width), ("high", height)):
        if not lo <= size <= hi:
            raise ConfigError(
                "field.scale_m",
                scale_m,
                f"makes the model domain {size:g} units "
                f"{name}: it must be within [{lo:g}, {hi:g}] model units",
            )


def model_steps(t_end_s: float, dt: float, time_scale_s: float) -> float:
    """Model steps the run takes: run.t_end_s / (model.dt * field.time_scale_s) (a float: may be huge)."""
    return t_end_s / (dt * time_scale_s)


def check_run_limits(
    md: GridParameters, t_end_s: float, time_scale_s: float, max_steps: int, max_memory_mb: float
) -> None:
    """Refuse a step count over run.max_steps, then a model memory estimate over
    run.max_memory_mb (grid size and history length; see cropduster.field.estimate_nbytes)."""
    steps = model_steps(t_end_s, md.dt, time_scale_s)
    if steps > max_steps:
        raise ConfigError(
            "run.t_end_s, model.dt",
            (t_end_s, md.dt),
            f"{steps:.3g} model steps exceed run.max_steps = {max_steps} "
            "(raise run.max_steps to allow a longer run)",
        )
    from cropduster.field import estimate_nbytes  # the field package is heavy: import on use

    horizon = max(100_000 * md.dt, 2.0 * (t_end_s / time_scale_s))  # as scenario.build_field_model
    need = estimate_nbytes(
        md.nx,
        md.ny,
        alpha=md.alpha,
        beta=md.beta,
        history=md.history,
        dt=md.dt,
        steps=math.ceil(steps),
        tolerance=md.tolerance,
        horizon=horizon,
    )
    mb = need / 2**20
    if mb > max_memory_mb:
        raise ConfigError(
            "model.nx, model.ny",
            (md.nx, md.ny),
            f"the model needs about {mb:.0f} MiB ({md.history} history), over "
            f"run.max_memory_mb = {max_memory_mb:g} (raise it if the machine "
            "has the memory)",
        )
