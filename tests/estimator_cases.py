"""Missions built in the estimator tests (not only the bundled ones): any orders, boundary, sources."""

from __future__ import annotations

from cropduster.config import Mission, loads_mission

TEMPLATE = """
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
goal_period = {period}
[run]
t_end = {t_end}
outputs = ["summary.json"]
"""

BOUNDARIES = {
    "neumann": 'kind = "neumann"\nflux = 0.0',
    "dirichlet": 'kind = "dirichlet"\nvalue = 0.0',
    "robin": 'kind = "robin"\nc1 = 0.0\nc2 = -0.5',
}


def source_toml(sources: list[tuple[str, str]]) -> str:
    """[[sources]] tables from (position or path TOML, rate TOML) pairs."""
    out = []
    for where, rate in sources:
        out.append(f"[[sources]]\n{where}\nrate = {rate}")
    return "\n".join(out)


def case(*, alpha: float = 1.0, beta: float = 2.0, boundary: str = "neumann", nx: int = 30,
         ny: int | None = None, dt: float = 0.002, k: float = 0.01, mesh: int = 8, noise: float = 0.0,
         period: float = 0.02, t_end: float = 2.0, scale: float = 1.0, ts: float = 1.0,
         width: float = 1.0, height: float = 1.0,
         sources: list[tuple[str, str]] | None = None, overrides: tuple[str, ...] = ()) -> Mission:
    """A mission on a width x height (model units) rectangle; sources default to Example I's."""
    w, h = width * scale, height * scale
    poly = f"[[0.0, 0.0], [{w}, 0.0], [{w}, {h}], [0.0, {h}]]"
    if sources is None:
        sources = [(f"position_m = [{0.8 * scale}, {0.2 * scale}]", '"20*exp(-t)"')]
    text = TEMPLATE.format(
        poly=poly, scale=scale, ts=ts, alpha=alpha, beta=beta, k=k, nx=nx, ny=ny or nx, dt=dt,
        boundary=BOUNDARIES[boundary], sources=source_toml(sources), mesh=mesh, noise=noise,
        period=period * ts, init=f"{0.5 * w}, {0.5 * h}", t_end=t_end * ts)
    return loads_mission(text, overrides=overrides)
