"""FieldModel: the pest density rho(x, y, t) under Caputo-in-time and/or Riesz-in-space diffusion.

    D_t^alpha rho = k * (d^beta/d|x|^beta + d^beta/d|y|^beta) rho + f_d - f_c

alpha = 1, beta = 2: backward Euler.  alpha < 1: L1 (exact or fast SOE history), implicit.
alpha = 1, beta < 2: Crank-Nicolson with the averaged source.  Lengths and times are model units
(the paper's unit square); the grid is `Grid`, arrays are (ny+1, nx+1) with values[j, i] at
(x_i, y_j). Sprays enter as sinks for the coming step and never remove more pest than is there.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence

import numpy as np

from cropduster.errors import ResultError

from .boundaries import Dirichlet, Neumann, Robin
from .grid import Grid
from .history import ExactL1History, FastL1History, l1_a0
from .operators import (
    DirichletLaplacian,
    NeumannLaplacian,
    SparseLUSolver,
    SpectralSolver,
    riesz_axis,
    robin_laplacian,
)
from .sources import PointSource, Spray

SourceFn = Callable[[np.ndarray, np.ndarray, float], np.ndarray]
_ZERO_WALLS = Dirichlet(0.0)


def _check_number(name: str, value: object) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float, np.floating, np.integer)):
        raise ValueError(f"{name} = {value!r}: must be a number")
    v = float(value)
    if not math.isfinite(v):
        raise ValueError(f"{name} = {value!r}: must be finite")
    return v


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
    dense nx^2 + ny^2 operator factors; for alpha < 1 the L1 history, one array per exponential
    of the sum-of-exponentials kernel (fast: about 1.1 + 0.6 log10(horizon/dt) per digit of
    tolerance, measured) or one per step, doubled as it grows (exact)."""
    nodes = nx * ny
    words = 16 * nodes
    if beta < 2.0:
        words += 4 * (nx * nx + ny * ny)
    if alpha < 1.0:
        if history == "exact":
            words += 2 * nodes * max(int(steps), 64)
        else:
            hz = max(horizon if horizon is not None else 100_000 * dt, 4 * dt)
            decades = max(math.log10(hz / dt), 1.0)
            digits = max(-math.log10(tolerance), 1.0)
            words += nodes * math.ceil(1.2 * (4 + digits * (1.1 + 0.6 * decades)))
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
            raise ValueError(f"grid = {grid!r}: must be a cropduster.field.Grid")
        self.grid = grid
        self.diffusivity = _check_number("diffusivity", diffusivity)
        if self.diffusivity <= 0:
            raise ValueError(f"diffusivity = {diffusivity!r}: must be > 0")
        self.dt = _check_number("dt", dt)
        if self.dt <= 0:
            raise ValueError(f"dt = {dt!r}: must be > 0")
        self.alpha = _check_number("alpha", alpha)
        if not 0.0 < self.alpha <= 1.0:
            raise ValueError(f"alpha = {alpha!r}: the Caputo order must lie in (0, 1]")
        self.beta = _check_number("beta", beta)
        if not 1.0 < self.beta <= 2.0:
            raise ValueError(f"beta = {beta!r}: the Riesz order must lie in (1, 2]")
        if not isinstance(boundary, (Dirichlet, Neumann, Robin)):
            raise ValueError(f"boundary = {boundary!r}: must be Dirichlet, Neumann or Robin")
        if self.beta < 2.0 and not (isinstance(boundary, Dirichlet) and boundary.value == 0.0):
            raise ValueError(
                f"boundary = {boundary!r}: the Riesz operator (beta = {beta!r} < 2) is defined with "
                "zero density outside the field; only Dirichlet(0.0) is supported"
            )
        if history not in ("fast", "exact"):
            raise ValueError(f"history = {history!r}: must be 'fast' or 'exact'")
        tol = _check_number("tolerance", tolerance)
        if not 1e-15 < tol < 0.1:
            raise ValueError(f"tolerance = {tolerance!r}: must lie in (1e-15, 0.1)")
        if solver not in ("auto", "spectral", "sparse"):
            raise ValueError(f"solver = {solver!r}: must be 'auto', 'spectral' or 'sparse'")
        self.boundary = boundary
        self._sources = self._check_sources(source)

        self._dirichlet = isinstance(boundary, Dirichlet)
        self._inner = (slice(1, -1), slice(1, -1)) if self._dirichlet else (slice(None), slice(None))
        ax, ay = self._axes()
        self._ax, self._ay = ax, ay
        self._offset = self.diffusivity * (ay.offset[:, None] + ax.offset[None, :])
        use_sparse = solver == "sparse"
        self._solver = SparseLUSolver(ax, ay) if use_sparse else SpectralSolver(ax, ay)

        self._u = self._initial(initial)
        self.t = 0.0
        self.steps = 0
        k, tau = self.diffusivity, self.dt
        if self.alpha < 1.0:
            self.scheme = "L1"
            self._a0 = l1_a0(self.alpha, tau)
            self._solver.factor(self._a0, k)
            shape = self._u[self._inner].shape
            if history == "exact":
                self.history: ExactL1History | FastL1History | None = ExactL1History(self.alpha, tau, shape)
            else:
                hz = horizon if horizon is not None else tau * 100_000
                self.history = FastL1History(self.alpha, tau, shape, tol, _check_number("horizon", hz))
        elif self.beta < 2.0:
            self.scheme = "Crank-Nicolson"
            self._a0 = 1.0 / tau
            self._solver.factor(1.0, 0.5 * tau * k)
            self.history = None
        else:
            self.scheme = "backward Euler"
            self._a0 = 1.0 / tau
            self._solver.factor(1.0 / tau, k)
            self.history = None
        self._f_prev: np.ndarray | None = None
        self.clipped = 0.0  # pest added back by clipping undershoot to zero (trapezoid amount)

    # ----------------------------------------------------------------- construction helpers
    def _axes(self):
        g, b = self.grid, self.boundary
        if self.beta < 2.0:
            return riesz_axis(g.nx, g.hx, self.beta), riesz_axis(g.ny, g.hy, self.beta)
        if isinstance(b, Dirichlet):
            return DirichletLaplacian(g.nx, g.hx, b.value), DirichletLaplacian(g.ny, g.hy, b.value)
        if isinstance(b, Neumann) or b.c2 == 0.0:
            return NeumannLaplacian(g.nx, g.hx, b.c1), NeumannLaplacian(g.ny, g.hy, b.c1)
        return robin_laplacian(g.nx, g.hx, b.c1, b.c2), robin_laplacian(g.ny, g.hy, b.c1, b.c2)

    def _check_sources(self, source) -> list:
        if source is None:
            return []
        items = list(source) if isinstance(source, (list, tuple)) else [source]
        for k, s in enumerate(items):
            if not (isinstance(s, PointSource) or callable(s)):
                raise ValueError(f"source[{k}] = {s!r}: must be a PointSource or a callable f(x, y, t)")
        return items

    def _initial(self, initial) -> np.ndarray:
        shape = self.grid.shape
        if initial is None:
            u = np.zeros(shape)
        elif np.isscalar(initial):
            u = np.full(shape, _check_number("initial", initial))
        else:
            u = np.array(initial, dtype=float)
            if u.shape != shape:
                raise ValueError(f"initial.shape = {u.shape}: must be the grid's {shape} (ny+1, nx+1)")
            if not np.isfinite(u).all():
                bad = np.argwhere(~np.isfinite(u))[0]
                raise ValueError(f"initial[{bad[0]}, {bad[1]}] = {u[tuple(bad)]!r}: must be finite")
        if self._dirichlet:
            self._set_walls(u)
        return u

    def _set_walls(self, u: np.ndarray) -> None:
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
        f = np.zeros(self.grid.shape)
        g = self.grid
        for k, s in enumerate(self._sources):
            if isinstance(s, PointSource):
                f += s(g, t)
            else:
                v = np.asarray(s(g.x, g.y, t), dtype=float)
                if v.shape != g.shape:
                    v = np.broadcast_to(v, g.shape) if v.ndim == 0 else v
                if v.shape != g.shape:
                    raise ValueError(f"source[{k}] returned shape {v.shape}: must be {g.shape}")
                f += v
        return f

    # ----------------------------------------------------------------- stepping
    def _sink(self, sprays: Sequence[Spray]) -> tuple[np.ndarray, np.ndarray]:
        """Total sink density rate (limited by the pest present) and the amount each spray removes."""
        if not sprays:
            return np.zeros(self.grid.shape), np.zeros(0)
        prints = []
        for k, s in enumerate(sprays):
            if not isinstance(s, Spray):
                raise ValueError(f"sprays[{k}] = {s!r}: must be a cropduster.field.Spray")
            prints.append(s.rate * s.footprint(self.grid))
        total = np.sum(prints, axis=0)
        # the sink alone may take at most what is there: s <= a0 * rho over one step
        cap = self._a0 * np.maximum(self._u, 0.0)
        with np.errstate(divide="ignore", invalid="ignore"):
            scale = np.where(total > cap, cap / np.where(total > 0, total, 1.0), 1.0)
        if self._dirichlet:  # wall nodes hold the boundary value: nothing to spray there
            scale[0, :] = scale[-1, :] = scale[:, 0] = scale[:, -1] = 0.0
        removed = np.array([self.grid.integrate(p * scale) * self.dt for p in prints])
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
        f_new = self.source_rate(t_new)
        inner = self._inner
        u_old = self._u[inner]
        k = self.diffusivity
        if self.scheme == "Crank-Nicolson":
            f_old = self._f_prev if self._f_prev is not None else self.source_rate(self.t)
            lu = self._ax.apply(u_old, 1) + self._ay.apply(u_old, 0)
            rhs = (
                u_old
                + 0.5 * self.dt * k * lu
                + self.dt * (0.5 * (f_old + f_new)[inner] - sink[inner] + self._offset)
            )
        else:  # a0 (u_old - S_n) + f - s + boundary terms, with as few full-grid passes as possible
            rhs = u_old - self.history.sum() if self.history is not None else u_old.copy()
            rhs *= self._a0
            rhs += f_new[inner]
            if sprays:
                rhs -= sink[inner]
            rhs += self._offset
        u_new = self._solver.solve(rhs)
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
            self.history.push(u_new - u_old)
        self._u[inner] = u_new
        self._f_prev = f_new
        self.t = t_new
        self.steps += 1
        return removed

    def _embed(self, inner: np.ndarray) -> np.ndarray:
        """An unknowns-shaped array placed on the full grid (zero on Dirichlet walls)."""
        if not self._dirichlet:
            return inner
        full = np.zeros(self.grid.shape)
        full[self._inner] = inner
        return full

    def advance(self, t_end: float, sprays: Sequence[Spray] = ()) -> np.ndarray:
        """Step until t is within dt/2 of t_end; returns the total amount each spray removed."""
        total = np.zeros(len(sprays))
        while self.t < t_end - 0.5 * self.dt:
            total += self.step(sprays)
        return total
