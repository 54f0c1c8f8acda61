"""Measuring an estimate against the truth: a truth run with sensor sampling, the two baselines
(linear interpolation with nearest outside the hull; smoothed thin-plate RBF), and the error norms.

The truth is cropduster.simulation.world's TruthWorld (the mission's FieldModel *with* its sources), sampled
at the sensors every ``sensors.period_s`` with Gaussian noise of ``sensors.noise_std``. Errors:
``block_error`` is the relative L1 error of the density averaged over square blocks (0.1 x 0.1 of
the unit square by default: swath-sized), ``node_error`` the relative L2 error at the grid nodes.
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from dataclasses import dataclass, replace

import numpy as np
from scipy.interpolate import LinearNDInterpolator, NearestNDInterpolator, RBFInterpolator

from cropduster.config import Mission, loads_mission
from cropduster.field import Grid, Spray
from cropduster.scenario import sensor_positions_model
from cropduster.sensors import ReadingBatch
from cropduster.simulation.world import TruthWorld

__all__ = [
    "Accuracy",
    "Snapshot",
    "accuracy",
    "block_error",
    "chequer_energy",
    "disc_amounts",
    "linear_baseline",
    "node_error",
    "peak_reading",
    "roughness",
    "rbf_baseline",
    "square_mission",
    "truth_run",
]


@dataclass
class Snapshot:
    """One sensor period of a truth run: mission time, the truth density, the readings."""

    t_s: float
    truth: np.ndarray
    readings: ReadingBatch
    positions_model: np.ndarray
    values: np.ndarray


def truth_run(
    mission: Mission,
    *,
    t_end_s: float | None = None,
    seed: int = 0,
    clock_offset_s: float = 0.0,
    sprays: Sequence[Spray] = (),
) -> Iterator[Snapshot]:
    """Step the truth world (cropduster.simulation.world: the mission's sources, and ``sprays`` as sinks all
    along) and yield its sample of every sensor period, stamped ``t + clock_offset_s`` on the sensor
    clock (e.g. 1.7e9 for a Unix-time gateway)."""
    world = TruthWorld(mission, seed=seed)
    period = float(mission.sensors.period_s)
    t_end = float(mission.run.t_end_s if t_end_s is None else t_end_s)
    n = 1
    while n * period <= t_end + 1e-9:
        t_s = n * period
        world.advance(t_s, sprays)
        batch = world.sample()
        stamped = ReadingBatch(t_s + clock_offset_s, batch.sensors, batch.positions_m, batch.values)
        yield Snapshot(
            t_s,
            np.array(world.model.values),
            stamped,
            sensor_positions_model(mission),
            np.array(batch.values),
        )
        n += 1


def _block_labels(grid: Grid, block: float) -> tuple[np.ndarray, int]:
    """Each grid node's block label (blocks about `block` wide) and the number of blocks."""
    nbx = max(1, round(grid.width / block))
    nby = max(1, round(grid.height / block))
    bx = np.minimum((grid.x / (grid.width / nbx)).astype(int), nbx - 1)
    by = np.minimum((grid.y / (grid.height / nby)).astype(int), nby - 1)
    return by * nbx + bx, nbx * nby


def block_error(grid: Grid, estimate: np.ndarray, truth: np.ndarray, block: float = 0.1) -> float:
    """Relative L1 error of the block averages (trapezoid-weighted) over block x block squares."""
    labels, count = _block_labels(grid, block)
    w = grid.weights
    est = np.bincount(labels.ravel(), (estimate * w).ravel(), count)
    tru = np.bincount(labels.ravel(), (truth * w).ravel(), count)
    return float(np.abs(est - tru).sum() / max(np.abs(tru).sum(), 1e-300))


def node_error(estimate: np.ndarray, truth: np.ndarray) -> float:
    """Relative L2 error at the grid nodes."""
    return float(np.sqrt(np.sum((estimate - truth) ** 2) / max(np.sum(truth**2), 1e-300)))


def roughness(values: np.ndarray) -> tuple[float, float]:
    """(total variation, high-frequency energy) of a grid array: the sum of |differences| between
    neighbouring nodes, and the sum of squared five-point Laplacians (the energy of grid-scale
    modes: a chequer of amplitude a adds 64 a^2 per node, a smooth field almost nothing). Both
    in grid units, to compare an estimate with its truth on the same grid."""
    v = np.asarray(values, dtype=float)
    tv = float(np.abs(np.diff(v, axis=0)).sum() + np.abs(np.diff(v, axis=1)).sum())
    lap = v[1:-1, 2:] + v[1:-1, :-2] + v[2:, 1:-1] + v[:-2, 1:-1] - 4.0 * v[1:-1, 1:-1]
    return tv, float(np.sum(lap**2))


def chequer_energy(grid: Grid, values: np.ndarray, coarse: Grid) -> float:
    """Energy of the chequer (-1)^(i+j) on a coarser grid (the estimator's control grid, about the
    sensor spacing: the ringing a user sees): `values` on `grid` interpolated at `coarse`'s nodes,
    then the sum of squares of the mixed difference [1 -2 1] x [1 -2 1] / 16 over its interior
    nodes, which is a chequer's amplitude at each node and zero for any f(x) + g(y)."""
    c = grid.sample(np.asarray(values, dtype=float), _nodes(coarse)).reshape(coarse.shape)
    cx = c[:, :-2] - 2.0 * c[:, 1:-1] + c[:, 2:]
    cxy = cx[:-2] - 2.0 * cx[1:-1] + cx[2:]
    return float(np.sum((cxy / 16.0) ** 2))


def _nodes(grid: Grid) -> np.ndarray:
    """The grid's nodes as points (k, 2)."""
    return np.column_stack([grid.x.ravel(), grid.y.ravel()])


def linear_baseline(grid: Grid, positions: np.ndarray, values: np.ndarray) -> np.ndarray:
    """Linear interpolation of the readings (Delaunay), nearest reading outside their hull."""
    nodes = _nodes(grid)
    lin = LinearNDInterpolator(positions, values)(nodes)
    out = np.where(np.isnan(lin), NearestNDInterpolator(positions, values)(nodes), lin)
    return out.reshape(grid.shape)


def rbf_baseline(grid: Grid, positions: np.ndarray, values: np.ndarray, smoothing: float) -> np.ndarray:
    """Thin-plate-spline RBF through the readings with the given smoothing."""
    rbf = RBFInterpolator(positions, values, kernel="thin_plate_spline", smoothing=smoothing)
    return rbf(_nodes(grid)).reshape(grid.shape)


RBF_SMOOTHINGS = (0.0, 1e-3, 1e-2, 1e-1, 1.0, 10.0, 100.0)


@dataclass
class Accuracy:
    """Errors averaged over the snapshot times: the estimator's, the baselines', the coverage."""

    noise_std: float
    estimate_block: float
    estimate_node: float
    linear_block: float
    linear_node: float
    rbf_block: float
    rbf_node: float
    rbf_smoothing: float
    coverage: float  # fraction of nodes whose truth lies within mean +- 2 std


def peak_reading(mission: Mission) -> float:
    """The largest noiseless reading of the run (the scale of the noise levels)."""
    quiet = replace(mission, sensors=replace(mission.sensors, noise_std=0.0))
    return max(float(s.values.max()) for s in truth_run(quiet))


def accuracy(
    mission: Mission,
    *,
    noise_fraction: float,
    snapshots_s: Sequence[float],
    seed: int = 0,
    smoothings: Sequence[float] = RBF_SMOOTHINGS,
    estimator_factory=None,
) -> Accuracy:
    """Run the truth with sensor noise = noise_fraction x the peak reading; at each snapshot time
    measure the estimate and both baselines (from the same latest readings). The RBF's smoothing
    is the best of ``smoothings`` for this run (an oracle choice: the strongest baseline)."""
    from cropduster.estimator.filter import Estimator

    sigma = noise_fraction * peak_reading(mission)
    m = replace(mission, sensors=replace(mission.sensors, noise_std=sigma))
    est = (estimator_factory or Estimator)(m)
    grid = est.grid
    want = sorted(snapshots_s)
    rows: list[tuple[float, float, float, float, float]] = []
    rbf: dict[float, list[tuple[float, float]]] = {s: [] for s in smoothings}
    for snap in truth_run(m, seed=seed):
        est.update(snap.t_s, snap.readings)
        if not want or snap.t_s < want[0] - 1e-9:
            continue
        want.pop(0)
        tru = snap.truth
        lin = linear_baseline(grid, snap.positions_model, snap.values)
        inside = np.abs(tru - est.mean) <= 2.0 * est.std
        rows.append(
            (
                block_error(grid, est.mean, tru),
                node_error(est.mean, tru),
                block_error(grid, lin, tru),
                node_error(lin, tru),
                float(np.mean(inside)),
            )
        )
        for s in smoothings:
            r = rbf_baseline(grid, snap.positions_model, snap.values, s)
            rbf[s].append((block_error(grid, r, tru), node_error(r, tru)))
    mean = np.mean(rows, axis=0)
    best = min(smoothings, key=lambda s: float(np.mean([b for b, _ in rbf[s]])))
    rb = np.mean(rbf[best], axis=0)
    return Accuracy(
        sigma,
        float(mean[0]),
        float(mean[1]),
        float(mean[2]),
        float(mean[3]),
        float(rb[0]),
        float(rb[1]),
        best,
        float(mean[4]),
    )


# ---------------------------------------------------------------- missions built in code (tests, bench)

_TEMPLATE = """
name = "estimator-case"
[field]
polygon_m = {poly}
scale_m = {scale}
time_scale_s = {ts}
[model]
alpha = {alpha}
beta = {beta}
diffusivity = {k}
nx = {nx}
ny = {ny}
dt = {dt}
[model.boundary]
{boundary}
{sources}
[sensors]
mesh = [{mesh}, {mesh}]
noise_std = {noise}
period_s = {period}
[vehicles]
count = 1
initial_m = [[{init}]]
[control]
goal_period_s = {period}
[run]
t_end_s = {t_end}
outputs = ["summary.json"]
"""

_BOUNDARIES = {
    "neumann": 'kind = "neumann"\nflux = 0.0',
    "dirichlet": 'kind = "dirichlet"\nvalue = 0.0',
    "robin": 'kind = "robin"\nc1 = 0.0\nc2 = -0.5',
}


def _source_toml(sources: list[tuple[str, str]]) -> str:
    """[[sources]] tables from (position or path TOML, rate TOML) pairs."""
    out = []
    for where, rate in sources:
        out.append(f"[[sources]]\n{where}\nrate = {rate}")
    return "\n".join(out)


def square_mission(
    *,
    alpha: float = 1.0,
    beta: float = 2.0,
    boundary: str = "neumann",
    nx: int = 30,
    ny: int | None = None,
    dt: float = 0.002,
    k: float = 0.01,
    mesh: int = 8,
    noise: float = 0.0,
    period: float = 0.02,
    t_end: float = 2.0,
    scale: float = 1.0,
    ts: float = 1.0,
    width: float = 1.0,
    height: float = 1.0,
    sources: list[tuple[str, str]] | None = None,
    overrides: tuple[str, ...] = (),
) -> Mission:
    """A mission on a width x height (model units) rectangle; sources default to Example I's."""
    w, h = width * scale, height * scale
    poly = f"[[0.0, 0.0], [{w}, 0.0], [{w}, {h}], [0.0, {h}]]"
    if sources is None:
        sources = [(f"position_m = [{0.8 * scale}, {0.2 * scale}]", '"20*exp(-t)"')]
    text = _TEMPLATE.format(
        poly=poly,
        scale=scale,
        ts=ts,
        alpha=alpha,
        beta=beta,
        k=k,
        nx=nx,
        ny=ny or nx,
        dt=dt,
        boundary=_BOUNDARIES[boundary],
        sources=_source_toml(sources),
        mesh=mesh,
        noise=noise,
        period=period * ts,
        init=f"{0.5 * w}, {0.5 * h}",
        t_end=t_end * ts,
    )
    return loads_mission(text, overrides=overrides)


def disc_amounts(
    grid: Grid, values: np.ndarray, centres: Sequence[tuple[float, float]], radius: float
) -> list[float]:
    """Trapezoid integral of a grid array over discs (model units) around each centre."""
    out = []
    for cx, cy in centres:
        mask = (grid.x - cx) ** 2 + (grid.y - cy) ** 2 <= radius**2
        out.append(float(np.sum(grid.weights * values * mask)))
    return out
