"""Mission (metres, seconds) -> field-model objects (model units).

The field model is a rectangle: it covers the field polygon's bounding box, [0, W] x [0, H] with
W, H = bbox size / scale_m (see `FieldSpec.to_model`). For a non-rectangular field the corners
outside the polygon are part of the model domain; sensors, drones and sources are inside.
"""

from __future__ import annotations

import numpy as np

from cropduster.config import BoundarySpec, Mission, SourceSpec
from cropduster.field import Dirichlet, FieldModel, Grid, Neumann, PointSource, Robin, Spray
from cropduster.field.model import SourceFn

__all__ = [
    "build_grid",
    "build_boundary",
    "build_sources",
    "build_field_model",
    "sensor_positions_model",
    "spray_radius_model",
    "sprays_at",
]


def build_grid(mission: Mission) -> Grid:
    """The mission's nx x ny grid over the field's bounding box, in model units."""
    return Grid(mission.model.nx, mission.model.ny, width=mission.field.width, height=mission.field.height)


def build_boundary(spec: BoundarySpec) -> Dirichlet | Neumann | Robin:
    """BoundarySpec -> the field package's boundary object."""
    return spec.to_field()


def _point_source(spec: SourceSpec) -> PointSource:
    # a fixed source gets a constant position (no per-step interpolation); both in model units
    """A mission source as the field's PointSource (model units)."""
    position = spec.position(0.0) if not spec.moving else spec.position
    return PointSource(position=position, rate=spec.rate)


def build_sources(mission: Mission) -> list[PointSource]:
    """The mission's sources as PointSources (position and rate functions of model time)."""
    return [_point_source(s) for s in mission.sources]


def build_field_model(
    mission: Mission, *, sources: bool = True, forcing: SourceFn | None = None
) -> FieldModel:
    """A FieldModel on the mission's grid, with its model parameters, boundary and (unless
    `sources=False`, e.g. for an estimator that must not know them) its pest sources, plus an
    optional extra `forcing` f(x, y, t) (model units; e.g. the estimator's source correction).

    The fast-history horizon covers at least twice the run (the model never assumes t_end)."""
    m = mission.model
    horizon = max(100_000 * m.dt, 2.0 * mission.t_end_model)
    return FieldModel(
        build_grid(mission),
        diffusivity=m.diffusivity,
        dt=m.dt,
        alpha=m.alpha,
        beta=m.beta,
        boundary=build_boundary(m.boundary),
        source=[*(build_sources(mission) if sources else []), *([forcing] if forcing else [])] or None,
        initial=m.initial,
        history=m.history,
        tolerance=m.tolerance,
        horizon=horizon,
    )


def sensor_positions_model(mission: Mission) -> np.ndarray:
    """Ground sensor positions (n, 2) in model units."""
    return np.asarray(mission.field.to_model(mission.sensors.positions_m), dtype=float).reshape(-1, 2)


def spray_radius_model(mission: Mission) -> float:
    """A drone's spray footprint radius (vehicles.footprint_radius_m) in model units."""
    return float(mission.vehicles.footprint_radius_m) / float(mission.field.scale_m)


def sprays_at(mission: Mission, positions_m: np.ndarray, rates: np.ndarray) -> list[tuple[int, Spray]]:
    """(vehicle index, Spray in model units) for every vehicle with a positive rate (model
    units), at its position (local metres, (n, 2))."""
    pos = np.asarray(mission.field.to_model(positions_m), dtype=float).reshape(-1, 2)
    radius = spray_radius_model(mission)
    return [
        (i, Spray(position=(float(pos[i, 0]), float(pos[i, 1])), rate=float(r), radius=radius))
        for i, r in enumerate(np.asarray(rates, dtype=float).reshape(-1))
        if r > 0
    ]
