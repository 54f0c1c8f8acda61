"""FieldModel: the pest density rho(x, y, t) under Caputo-in-time and/or Riesz-in-space diffusion.

    D_t^alpha rho = k * (d^beta/d|x|^beta + d^beta/d|y|^beta) rho + f_d - f_c

alpha = 1, beta = 2: backward Euler.  alpha < 1: L1 (exact or fast SOE history), implicit.
alpha = 1, beta < 2: Crank-Nicolson with the averaged source. The scheme, its history and the
solver are registered types (schemes.SCHEMES, history.HISTORIES, operators.SOLVERS); the
parameters are checked once, by parameters.check_parameters.  Lengths and times are model units
(the paper's unit square); the grid is `Grid`, arrays are (ny+1, nx+1) with values[j, i] at
(x_i, y_j). Sprays enter as sinks for the coming step and never remove more pest than is there.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import numpy as np

from cropduster.errors import ConfigError, ResultError
from cropduster.validate import real

from .boundaries import Dirichlet, Neumann, Robin
from .grid import Grid
from .history import HISTORIES
from .operators import SOLVERS, DirichletLaplacian, NeumannLaplacian, riesz_axis, robin_laplacian
from .parameters import check_parameters
from .schemes import select_scheme
from .sources import PointSource, Spray

SourceFn = Callable[[np.ndarray, np.ndarray, float], np.ndarray]
_ZERO_WALLS = Dirichlet(0.0)


def estimate_nbytes(
    nx: int,
    ny: int,
    *,
    alpha: float = 1.0,
    beta: float = 2.0,
    history: str = "fast",
    dt: float = 1e-3,
    steps: int = 0,
    tolerance: float = 1e-9,
    horizon: float | None = None,
) -> int:
    """Bytes a FieldModel on an nx x ny grid will hold (within about 2x of tracemalloc's peak):
    ~16 grid-sized float arrays (state, right-hand side, solver, temporaries); for beta < 2 the
    dense nx^2 + ny^2 operator factors; for alpha < 1 the L1 history (its `History.words`)."""
    nodes = nx * ny
    words = 16 * nodes
    if beta < 2.0:
        words += 4 * (nx * nx + ny * ny)
    if alpha < 1.0:
        words += HISTORIES[history].words(nodes, dt=dt, steps=steps, tolerance=tolerance, horizon=horizon)
    return 8 * words


MAX_DENSITY = 1e150  # a density beyond this (or NaN/inf) means the run has left float64 behind


class FieldModel:
    """Implicit, unconditionally stable stepping of the fractional diffusion model on a Grid."""

    def __init__(
        self,
        grid: Grid,
        *,
        diffusivity: float,
        dt: float,
        alpha: float = 1.0,
        beta: float = 2.0,
        boundary: Dirichlet | Neumann | Robin = _ZERO_WALLS,
        source: SourceFn | PointSource | Sequence[SourceFn | PointSource] | None = None,
        initial: np.ndarray | float | None = None,
        history: str = "fast",
        tolerance: float = 1e-9,
        horizon: float | None = None,
        solver: str = "auto",
    ) -> None:
        if not isinstance(grid, Grid):
            raise ConfigError("grid", grid, "must be a cropduster.field.Grid")
        self.grid = grid
        p = check_parameters(
            diffusivity=diffusivity,
            dt=dt,
            alpha=alpha,
            beta=beta,
            boundary=boundary,
            history=history,
            tolerance=tolerance,
            solver=solver,
        )
        self.diffusivity, self.dt = p["diffusivity"], p["dt"]
        self.alpha, self.beta = p["alpha"], p["beta"]
        self.boundary = boundary
        self._sources = self._check_sources(source)

        self._dirichlet = isinstance(boundary, Dirichlet)
        self.inner = (slice(1, -1), slice(1, -1)) if self._dirichlet else (slice(None), slice(None))
        ax, ay = self._axes()
        self.ax, self.ay = ax, ay
        self.offset = self.diffusivity * (ay.offset[:, None] + ax.offset[None, :])
        self.solver = SOLVERS["spectral" if solver == "auto" else solver](ax, ay)

        self._u = self._initial(initial)
        self.t = 0.0
        self.steps = 0
        hz = real("horizon", horizon) if horizon is not None else self.dt * 100_000
        scheme = select_scheme(self.alpha, self.beta)
        self._scheme = scheme(self, HISTORIES[history], p["tolerance"], hz)
        self.scheme = scheme.name
        self.history = self._scheme.history
        self._a0 = self._scheme.a0
        self.last_source: np.ndarray | None = None  # the source rate of the last step
        self.clipped = 0.0  # pest added back by clipping undershoot to zero (trapezoid amount)
        self._no_sink: np.ndarray | None = None  # the sink of a step without sprays
        self._source_grids: list[tuple[np.ndarray, list]] | None = None  # see _step_source

    # ----------------------------------------------------------------- construction helpers
    def _axes(self):
        """The two axis operators: Riesz for beta < 2, else the Laplacian of the boundary's kind."""
        g, b = self.grid, self.boundary
        if self.beta < 2.0:
            return riesz_axis(g.nx, g.hx, self.beta), riesz_axis(g.ny, g.hy, self.beta)
        if isinstance(b, Dirichlet):
            return DirichletLaplacian(g.nx, g.hx, b.value), DirichletLaplacian(g.ny, g.hy, b.value)
        if isinstance(b, Neumann) or b.c2 == 0.0:
            return NeumannLaplacian(g.nx, g.hx, b.c1), NeumannLaplacian(g.ny, g.hy, b.c1)
        return robin_laplacian(g.nx, g.hx, b.c1, b.c2), robin_laplacian(g.ny, g.hy, b.c1, b.c2)

    def _check_sources(self, source) -> list:
        """The sources as a list, each a PointSource or a callable f(x, y, t)."""
        if source is None:
            return []
        items = list(source) if isinstance(source, (list, tuple)) else [source]
        for k, s in enumerate(items):
            if not (isinstance(s, PointSource) or callable(s)):
                raise ConfigError(f"source[{k}]", s, "must be a PointSource or a callable f(x, y, t)")
        return items

    def _initial(self, initial) -> np.ndarray:
        """The initial density on the grid: zero, a constant or an array of the grid's shape."""
        shape = self.grid.shape
        if initial is None:
            u = np.zeros(shape)
        elif np.isscalar(initial):
            u = np.full(shape, real("initial", initial))
        else:
            u = np.array(initial, dtype=float)
            if u.shape != shape:
                raise ConfigError("initial.shape", u.shape, f"must be the grid's {shape} (ny+1, nx+1)")
            if not np.isfinite(u).all():
                bad = np.argwhere(~np.isfinite(u))[0]
                raise ConfigError(f"initial[{bad[0]}, {bad[1]}]", u[tuple(bad)], "must be finite")
        if self._dirichlet:
            self._set_walls(u)
        return u

    def _set_walls(self, u: np.ndarray) -> None:
        """Set the Dirichlet walls of u to the boundary value, in place."""
        assert isinstance(self.boundary, Dirichlet)
        v = self.boundary.value
        u[0, :] = u[-1, :] = v
        u[:, 0] = u[:, -1] = v

    # ----------------------------------------------------------------- state
    @property
    def values(self) -> np.ndarray:
        """The density on the grid, (ny+1, nx+1), values[j, i] at (x_i, y_j); read-only view."""
        v = self._u.view()
        v.flags.writeable = False
        return v

    def amount(self) -> float:
        """Total pest: trapezoid integral of rho over the field (conserved under homogeneous Neumann)."""
        return self.grid.integrate(self._u)

    def sample(self, points: np.ndarray) -> np.ndarray:
        """Bilinear density at points (k, 2) in model units (what a ground sensor reads)."""
        return self.grid.sample(self._u, points)

    def source_rate(self, t: float) -> np.ndarray:
        """f_d(x, y, t) on the grid: the sum of all sources."""
        g = self.grid
        f: np.ndarray | None = None
        for k, s in enumerate(self._sources):
            if isinstance(s, PointSource):
                v = s(g, t)
                if f is None:  # a fresh array: the sum starts from it (0 + v is v)
                    f = v
                    continue
            else:
                v = np.asarray(s(g.x, g.y, t), dtype=float)
                if v.shape != g.shape:
                    v = np.broadcast_to(v, g.shape) if v.ndim == 0 else v
                if v.shape != g.shape:
                    raise ConfigError(f"source[{k}](x, y, t).shape", v.shape, f"must be the grid's {g.shape}")
            if f is None:
                f = np.zeros(g.shape)
            f += v
        return f if f is not None else np.zeros(g.shape)

    def _step_source(self, t: float) -> np.ndarray:
        """source_rate(t) for the step (read-only). Point sources only: written into one of two
        kept grids, the last step's one being `last_source` (no grid-sized allocation a step,
        docs/design.md "Field step"); only their previous patches are cleared."""
        if not self._sources or not all(isinstance(s, PointSource) for s in self._sources):
            return self.source_rate(t)
        if self._source_grids is None:
            self._source_grids = [(np.zeros(self.grid.shape), []), (np.zeros(self.grid.shape), [])]
        f, marks = self._source_grids[self.steps % 2]
        for rows, cols in marks:
            f[rows, cols] = 0.0
        marks.clear()
        for s in self._sources:
            rows, cols, v = s.patch(self.grid, t)
            f[rows, cols] += v  # in source order, as source_rate sums them (0 + v is v)
            marks.append((rows, cols))
        out = f.view()
        out.flags.writeable = False
        return out

    # ----------------------------------------------------------------- stepping
    def _sink(self, sprays: Sequence[Spray]) -> tuple[np.ndarray, np.ndarray]:
        """Total sink density rate (limited by the pest present) and the amount each spray removes."""
        if not sprays:  # one read-only zero grid for every step without sprays (no allocation)
            if self._no_sink is None:
                self._no_sink = np.zeros(self.grid.shape)
                self._no_sink.flags.writeable = False
            return self._no_sink, np.zeros(0)
        total = np.zeros(self.grid.shape)
        patches = []
        for k, s in enumerate(sprays):
            if not isinstance(s, Spray):
                raise ConfigError(f"sprays[{k}]", s, "must be a cropduster.field.Spray")
            rows, cols, values = s.patch(self.grid)
            p = s.rate * values
            total[rows, cols] += p  # in spray order: the sum np.sum(footprints, axis=0) forms
            patches.append((rows, cols, p))
        # the sink alone may take at most what is there: s <= a0 * rho over one step
        cap = self._a0 * np.maximum(self._u, 0.0)
        with np.errstate(divide="ignore", invalid="ignore"):
            scale = np.where(total > cap, cap / np.where(total > 0, total, 1.0), 1.0)
        if self._dirichlet:  # wall nodes hold the boundary value: nothing to spray there
            scale[0, :] = scale[-1, :] = scale[:, 0] = scale[:, -1] = 0.0
        w = self.grid.weights
        removed = np.array(
            [float(np.sum(w[rows, cols] * (p * scale[rows, cols]))) * self.dt for rows, cols, p in patches]
        )
        return total * scale, removed

    def step(self, sprays: Sequence[Spray] = ()) -> np.ndarray:
        """Advance one dt with `sprays` acting as sinks during this step.

        Returns, per spray, the sink it applied: (grid integral of its density rate) * dt, its rate
        cut node by node where it would take more pest than there is. For alpha = 1 this is exactly
        the drop of amount(); for alpha < 1 the Caputo memory spreads a sink's effect over later
        steps (D^alpha A = -s gives A = A0 - I^alpha s), so amount() responds by a different figure.
        """
        sink, removed = self._sink(sprays)
        t_new = self.t + self.dt
        f_new = self._step_source(t_new)
        inner = self.inner
        u_old = self._u[inner]
        rhs = self._scheme.rhs(self, u_old, f_new, sink, bool(sprays))
        u_new = self.solver.solve(rhs, overwrite=True)  # the scheme's fresh right-hand side
        if sprays:  # implicit diffusion may undershoot beside a sink: clip, and account for it
            below = np.minimum(u_new, 0.0)
            if below.any():
                self.clipped += -self.grid.integrate(self._embed(below))
                np.maximum(u_new, 0.0, out=u_new)
        hi, lo = float(u_new.max()), float(u_new.min())  # NaN fails both tests below
        if not (hi <= MAX_DENSITY and lo >= -MAX_DENSITY):
            raise ResultError(
                f"field density {hi if not hi <= MAX_DENSITY else lo:g} at model t = "
                f"{t_new:g}: not a finite result within +-{MAX_DENSITY:g} (check the "
                "sources' rates and the model's scales)"
            )
        if self.history is not None:
            self.history.push_change(u_new, u_old)
        self._u[inner] = u_new
        self.last_source = f_new
        self.t = t_new
        self.steps += 1
        return removed

    def _embed(self, inner: np.ndarray) -> np.ndarray:
        """An unknowns-shaped array placed on the full grid (zero on Dirichlet walls)."""
        if not self._dirichlet:
            return inner
        full = np.zeros(self.grid.shape)
        full[self.inner] = inner
        return full

    def advance(self, t_end: float, sprays: Sequence[Spray] = ()) -> np.ndarray:
        """Step until t is within dt/2 of t_end; returns the total amount each spray removed."""
        total = np.zeros(len(sprays))
        while self.t < t_end - 0.5 * self.dt:
            total += self.step(sprays)
        return total
