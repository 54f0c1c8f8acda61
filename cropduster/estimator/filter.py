"""The estimator: the mission's own field model assimilating ground-sensor readings (sources unknown).

Method: a reduced-order Kalman filter whose corrections enter the field model as sources.

Why this one. The budget (<= 20 ms per update on 129^2 with 841 readings, 10 model steps per
sensor period) affords one propagation of the field model per update: an ensemble Kalman filter
(tens of members, each carrying its own Caputo memory) costs tens of propagations, and a batch
source inversion needs the model's response to every candidate source. So the one propagated field
is the mean, run by the real model (memory, long jumps, boundaries, sprays exact); the uncertainty
is carried on a small control grid with a fixed correlation shape and variances measured from the
innovations. What it gives up: the covariance is not propagated through the dynamics (the plume's
own correlation is approximated by the prior's), so the gain is suboptimal; the measured errors in
docs/results.md are what it achieves.

* Prediction is the mission's FieldModel itself (grid, alpha, beta, diffusivity, boundary, dt, built
  by ``build_field_model(mission, sources=False)``), so every order 0 < alpha <= 1, 1 < beta <= 2
  and every boundary the model supports is predicted by the same solver that makes the truth, with
  its Caputo memory and Riesz long jumps. The reported sprays are its known sinks, exactly as in
  ``FieldModel.step``. The mission's ``[[sources]]`` are never read.
* The unknown pest sources are a state of the filter: a source-rate field s(x), held on a coarse
  control grid (spacing about half the correlation length, which is the sensor spacing; at most
  21 nodes along the longer side, one spacing in both directions, never finer than the model
  grid) and prolonged bilinearly to the model grid. It is a random walk, so sources may start,
  move and stop. Square control cells matter: capping each side alone on an oblong field left the
  short side's control rows closer than the sensor rows, a grid-scale mode that neither the
  readings nor the prior hold, and the source walk wound it up into the demo's chequered ringing
  (docs/results.md, the estimator). It may dip below zero where the model
  over-predicts (clipping it would bias the estimate upward). Where the node cap sets the spacing
  (above half the correlation length) the prior no longer holds the grid's 2h modes, and fitting a
  point source's spike, sharper than the control grid's hat, winds a chequer (-1)^(i+j) into the
  source that the readings then barely see (sensors between control nodes, its density diffused
  within seconds): it outlived the true source threefold in the demo. So each analysis there gives
  the source 3 % of its binomial smoothing (``source_smoother``): the chequer decays by 3 % per
  analysis, the source's sum and its smooth part stay (docs/results.md, the demo's estimate).
* Analysis (each update): the innovations d = y - H u (each reading against the model at its own
  time, bilinear at its own position) are spread onto the control grid by the Kalman (information)
  form dc = (B^-1 + G^T R^-1 G)^-1 G^T R^-1 d with G = H * prolongation, R diagonal (below) and
  B = D C D: C a Matern-like correlation (the inverse of (I - l^2 Lap)^2, normalised), D the
  per-node forecast std. This is the density increment; the source increment follows the
  critically damped alpha-beta rule of a tracked rate, ds = a/(2 - a) dc / g, a = 1 - p_a/p_f
  the node's variance reduction (only where readings are informative does the source learn).
* Increments enter as sources, consistent with the Caputo memory: the density increment is released
  as a forcing dc/g over the next sensor period (incremental analysis update), g being the model's
  own response to a unit source over that period (g = w dt for alpha = 1; the L1 response, about
  t^alpha / Gamma(1 + alpha), for alpha < 1). So the memory holds the correction as it would hold
  a real deposit, and no state is overwritten. ``mean`` is the model state plus the increment not
  yet released, clipped at zero.
* Robustness (cropduster.estimator.robust): the innovations are Huber-gated, clipped at 4
  forecast std sqrt(R_i + (G sqrt(p_f))_i^2), so one wild reading moves the analysis by a bounded
  amount; a factorisation that fails (or is not finite) keeps the forecast for that update, logged
  and counted in ``fallbacks``. The estimate is held at or below ``bound`` = 4 x the largest
  accepted reading (a clipped one counts at most the forecast plus its clipped innovation), the
  source rate at bound / g and each step's release so that it cannot carry the model past the
  bound (anti-windup: readings the control grid cannot reconcile must not wind the source up).
* Variances: p_f = p_a + q per update, capped at (largest accepted reading)^2; q is measured from
  the innovations (gated at 30 forecast std: a new plume opens the gate within a few updates, one
  wild reading cannot), node by node (their excess over sigma_o^2, averaged in space with the
  prior correlation as weights and over ~10 updates), so the filter tightens where the model
  explains the readings and opens up where a source starts or stops. The analysis factorisation
  is reused while the variances stay within 15 % (rms), carrying its variance reduction over.
  ``std`` = sqrt(p_a) prolonged: small near readings just assimilated, growing away from them.
* Observation error: R_i = sigma_o^2 + the representation error at the reading. sigma_o =
  ``sensors.noise_std``; when it is 0 the readings are taken as exact up to 0.1 % of the largest
  reading seen, and at least 1e-12 (the analysis then fits them almost exactly, the gates scale
  with the batch's largest reading, and no representation error is measured: a filter still
  converging has analysis residuals that are not R). The representation error is measured per
  control node from the analysis residuals (Desroziers: E[d_analysis d_forecast] = R), counted
  where it exceeds 10 sigma_o^2 and averaged like q: readings that conflict below the control
  grid's scale (a drone's own sensor in its spray crater beside a ground sensor, 40 liars beside
  honest sensors) are then fitted less tightly instead of driving the source without end.
* Stability and memory: implicit, unconditionally stable model steps; the filter's arrays are a
  fixed set sized by the grid and control grid (the only cache is the last reading layout), so
  memory is flat over a mission.

Units: ``t_s`` seconds on the mission clock (model time = t_s / field.time_scale_s); ``mean``,
``std``: density in model units on the model grid, shape (ny + 1, nx + 1), [j, i] at (x_i, y_j).
"""

from __future__ import annotations

import logging
import math
from collections.abc import Iterable, Sequence

import numpy as np
import scipy.sparse as sp
from scipy.linalg import cho_solve, lapack
from threadpoolctl import ThreadpoolController

from cropduster.config import Mission
from cropduster.estimator.robust import BOUND_FACTOR, default_max_value, factorise, forecast_std, huber_gate
from cropduster.field import Grid, Spray
from cropduster.field.history import l1_a0, l1_weights
from cropduster.scenario import build_field_model
from cropduster.sensors import Checked, ReadingValidator

__all__ = ["Estimator", "source_smoother"]

log = logging.getLogger(__name__)

_EXACT_FRACTION = 1e-3  # noise_std = 0: readings exact to this fraction of the largest one seen
# The analysis matrices are small (<= 441^2): one BLAS thread is as fast as many on an idle machine,
# and many threads on a loaded 2-core one were measured 200x slower (a 576^2 Cholesky 2 s vs 8 ms).
_BLAS = ThreadpoolController()


def _inverse_diagonal(c: np.ndarray) -> np.ndarray | None:
    """diag(A^-1) from A's upper Cholesky factor U (A = U^T U, so A^-1 = U^-1 U^-T and its
    diagonal is the squared row norms of U^-1): one triangular inverse, half of what inverting
    A whole (LAPACK dpotri) costs. None if U is singular. Only U's upper triangle is read."""
    inv, info = lapack.dtrtri(c, lower=0)
    if info != 0:
        return None
    u = np.triu(inv)
    return np.einsum("ij,ij->i", u, u)


_REFACTOR = 0.15  # refactor the analysis when the variances moved by more than this (rms log ratio)
_EMA = 0.1  # weight of the newest update in the running innovation excess
_REP_FLOOR = 10.0  # representation error counts where the analysis misfit exceeds 10 noise variances
_Q_GATE = 30.0  # innovations measured for the process noise are clipped at this many forecast std
# the share of its binomial smoothing the source takes at each analysis (docs/results.md, the
# demo's estimate: the source's chequer winds up at the point source and then barely decays)
_SOURCE_SMOOTHING = 0.03


def _moved_r(r_i: np.ndarray, used: np.ndarray) -> bool:
    """Did the readings' error variances move by more than _REFACTOR (rms log ratio)?"""
    if r_i.shape != used.shape:
        return True
    return float(np.sqrt(np.mean(np.log(r_i / used) ** 2))) > _REFACTOR


def _neumann_second_difference(n: int, h: float) -> sp.csr_matrix:
    """1-D second difference on n nodes with zero-flux ends (for the prior's smoothness only)."""
    main = np.full(n, -2.0)
    main[[0, -1]] = -1.0
    off = np.ones(n - 1)
    return sp.diags([off, main, off], [-1, 0, 1], format="csr") / h**2


def _binomial(n: int, h: float) -> sp.csr_matrix:
    """The 1-D binomial smoother [1 2 1] / 4 on n nodes with zero-flux ends (I + h^2/4 the second
    difference): it removes the 2h mode whole and keeps the sum."""
    return (sp.identity(n, format="csr") + 0.25 * h**2 * _neumann_second_difference(n, h)).tocsr()


def source_smoother(control: Grid, kappa: float) -> sp.csr_matrix:
    """(1 - kappa) I + kappa S on the control grid's nodes, S the binomial smoother along both axes:
    what each analysis applies to the source, so that its chequer (-1)^(i+j), which the readings
    barely see, decays by 1 - kappa per analysis while its sum and its smooth part stay."""
    s = sp.kron(_binomial(control.ny + 1, control.hy), _binomial(control.nx + 1, control.hx), format="csr")
    return ((1.0 - kappa) * sp.identity(s.shape[0], format="csr") + kappa * s).tocsr()


def _bilinear_matrix(grid: Grid, points: np.ndarray) -> sp.csr_matrix:
    """Sparse (k, nodes) matrix of the bilinear interpolation of grid values at points (k, 2)."""
    i, j, w = grid.bilinear(points)
    nx1 = grid.nx + 1
    cols = np.stack([j * nx1 + i, j * nx1 + i + 1, (j + 1) * nx1 + i, (j + 1) * nx1 + i + 1], axis=1)
    rows = np.repeat(np.arange(len(points)), 4)
    return sp.csr_matrix((w.ravel(), (rows, cols.ravel())), shape=(len(points), grid.shape[0] * nx1))


def _window_response(alpha: float, dt: float, steps: int) -> np.ndarray:
    """Cumulative response u_k (k = 0..steps) of D^alpha u = 1 from rest, no diffusion, in the
    model's own time discretisation (L1 for alpha < 1, plain steps for alpha = 1)."""
    if alpha >= 1.0:
        return dt * np.arange(steps + 1, dtype=float)
    a0 = l1_a0(alpha, dt)
    b = l1_weights(steps, alpha)
    d = np.zeros(steps + 1)  # d[k] = u_k - u_{k-1}
    for k in range(1, steps + 1):
        memory = float(np.dot(b[1:k], d[k - 1 : 0 : -1])) if k > 1 else 0.0
        d[k] = (1.0 / a0 - memory) / b[0]
    return np.cumsum(d)


class Estimator:
    """The pest density estimate of one mission from its ground-sensor readings (see module doc)."""

    def __init__(
        self,
        mission: Mission,
        *,
        correlation_length: float | None = None,
        max_control_nodes: int = 21,
        source_smoothing: float = _SOURCE_SMOOTHING,
    ) -> None:
        self.mission = mission
        f = mission.field
        self._ts = float(f.time_scale_s)
        self._release = np.zeros(0)  # forcing array handed to the model (set below)
        self.model = build_field_model(mission, sources=False, forcing=self._forcing)
        g = self.model.grid
        self.grid = g
        self._release = np.zeros(g.shape)
        self._source_fine = np.zeros(g.shape)
        self._iau_fine = np.zeros(g.shape)
        self.validator = ReadingValidator(mission)
        if mission.sensors.max_value is None:
            self.validator.max_value = default_max_value(mission) or math.inf
        self.t_s = float(self.model.t) * self._ts
        self.noise_std = float(mission.sensors.noise_std)

        # control grid: spacing about half the correlation length (= the sensor spacing)
        n_sensors = max(1, mission.sensors.count)
        spacing = math.sqrt(g.width * g.height / n_sensors)
        self.correlation_length = float(correlation_length or max(spacing, 2.0 * max(g.hx, g.hy)))
        # one spacing in both directions: where the node cap binds on an oblong field, capping each
        # direction alone leaves the short side's control rows closer than the sensor rows, a
        # grid-scale mode neither the readings nor the prior hold (the chequered ringing, docs/results.md)
        cap = max(g.width, g.height) / (max_control_nodes - 1)
        h = max(0.5 * self.correlation_length, cap)
        ncx = int(min(g.nx, max(2, math.ceil(g.width / h - 1e-9))))
        ncy = int(min(g.ny, max(2, math.ceil(g.height / h - 1e-9))))
        self.control = Grid(ncx, ncy, width=g.width, height=g.height)
        nodes = np.column_stack([g.x.ravel(), g.y.ravel()])
        self._prolong = _bilinear_matrix(self.control, nodes)  # (fine nodes, control nodes)
        if not 0.0 <= source_smoothing <= 1.0:
            raise ValueError(f"source_smoothing = {source_smoothing!r}: must be in [0, 1]")
        # where the node cap leaves the control spacing above half the correlation length, the
        # prior no longer holds the grid's 2h modes: the source is smoothed instead (module doc)
        coarse = h > 0.5 * self.correlation_length * (1.0 + 1e-9)
        smoothed = coarse and source_smoothing > 0
        self._smooth = source_smoother(self.control, source_smoothing) if smoothed else None
        self._precision = self._prior_precision()
        m = self._precision.shape[0]
        self._p = np.zeros(m)  # analysis variance per control node (the initial state is known)
        self._source = np.zeros(m)  # source rate per control node
        self._pending = np.zeros(m)  # density increment not yet released

        # the increment is released over one sensor period, w model steps
        dt = float(mission.model.dt)
        self._w = max(1, round(float(mission.sensors.period_s) / (dt * self._ts)))
        resp = _window_response(float(mission.model.alpha), dt, self._w)
        self._gain = float(resp[-1])
        self._released_fraction = resp / resp[-1]
        self._since = self._w  # steps since the last analysis

        self._q: float | np.ndarray = 0.0  # the last process noise (variance per update, per node)
        self._excess = np.zeros(0)  # running innovation excess over sigma_o^2 per control node
        self._excess_n = 0
        self._rep = np.zeros(0)  # representation error variance per control node (Desroziers)
        self._rep_n = 0
        self._peak = 0.0  # largest accepted |reading| (cropduster.estimator.robust)
        self._initial_max = float(np.max(np.abs(self.model.values), initial=0.0))
        self._step_response = float(resp[1])  # a unit forcing's effect over one model step
        self._layout: tuple[bytes, sp.csr_matrix, np.ndarray] | None = None
        self._factor: tuple | None = None  # (Cholesky of the analysis matrix, r, p_f, p_a) reused
        self.last: Checked = Checked()
        self.gated = 0  # readings the last analysis downweighted (cropduster.estimator.robust)
        self.fallbacks = 0  # analyses that kept the forecast (failed factorisation)
        self._mean = np.array(self.model.values, dtype=float)
        self._std = np.zeros(g.shape)

    # ------------------------------------------------------------------ public state
    @property
    def mean(self) -> np.ndarray:
        """Estimated density (model units) on the model grid, (ny+1, nx+1), never negative."""
        return self._mean

    @property
    def std(self) -> np.ndarray:
        """The estimate's own standard deviation on the model grid, (ny+1, nx+1)."""
        return self._std

    def amount(self) -> float:
        """Estimated total pest: trapezoid integral of `mean` over the field (model units)."""
        return self.grid.integrate(self._mean)

    @property
    def counts(self):
        """Readings accepted and rejected so far, by reason (see cropduster.sensors)."""
        return self.validator.counts

    @property
    def source_rate(self) -> np.ndarray:
        """The estimated source rate field (model amount per model area per model time)."""
        return self._source_fine

    # ------------------------------------------------------------------ the update
    def update(self, t_s: float, readings: Iterable[object] = (), sprays: Sequence[Spray] = ()) -> None:
        """Advance the estimate to mission time ``t_s`` (s) with ``sprays`` (model units) as known
        sinks, assimilating ``readings`` (cropduster.sensors.Reading) each at its own time."""
        t_s = float(t_s)
        if not math.isfinite(t_s) or t_s < self.t_s - 1e-9 * max(1.0, abs(self.t_s)):
            raise ValueError(f"t_s = {t_s!r}: must be finite and not before the estimate's {self.t_s!r}")
        checked = self.validator.check(readings, t_s)
        self.last = checked
        n = len(checked)
        val = checked.values
        pos = self.mission.field.to_model(checked.positions_m).reshape(-1, 2)
        np.clip(pos[:, 0], 0.0, self.grid.width, out=pos[:, 0])
        np.clip(pos[:, 1], 0.0, self.grid.height, out=pos[:, 1])
        t_obs = np.asarray(checked.t_mission_s, dtype=float) / self._ts
        obs_fine, obs_ctrl = self._observation(pos) if n else (None, None)
        predicted = self._advance(t_s / self._ts, t_obs, obs_fine, obs_ctrl, sprays)
        self.t_s = t_s
        if n:
            with _BLAS.limit(limits=1, user_api="blas"):
                self._analyse(val, val - predicted, obs_ctrl)
        elif self._excess_n:  # nothing read: the uncertainty grows as in a forecast
            self._p = np.minimum(self._p + self._q, self._peak**2 + self._sigma_o() ** 2)
            self._std = np.sqrt(self._prolong @ self._p).reshape(self.grid.shape)
        left = 1.0 - self._released_fraction[min(self._since, self._w)]
        pending = self._prolong @ (left * self._pending)
        self._mean = np.clip(self.model.values + pending.reshape(self.grid.shape), 0.0, self.bound)

    @property
    def bound(self) -> float:
        """The estimate's ceiling: BOUND_FACTOR x the largest accepted reading (or initial density)."""
        return BOUND_FACTOR * max(self._peak, self._initial_max)

    # ------------------------------------------------------------------ internals
    def _forcing(self, x: np.ndarray, y: np.ndarray, t: float) -> np.ndarray:
        """The model's source term: the release of this sensor period (the same at every node call)."""
        return self._release

    def _set_release(self) -> None:
        """The release: the source field plus, during the IAU window, the increment's forcing,
        limited so that one step cannot carry the model past +-bound (anti-windup: readings the
        control grid cannot reconcile must not integrate the source without end)."""
        if self._since < self._w:
            np.add(self._source_fine, self._iau_fine, out=self._release)
        else:
            self._release[...] = self._source_fine
        b = self.bound
        if b > 0:
            u = self.model.values
            np.minimum(self._release, (b - u) / self._step_response, out=self._release)
            np.maximum(self._release, (-b - u) / self._step_response, out=self._release)

    def _advance(self, t_end: float, t_obs: np.ndarray, obs_fine, obs_ctrl, sprays) -> np.ndarray:
        """Step the model to t_end; returns the prediction of each reading at its own time."""
        model = self.model
        predicted = np.empty(len(t_obs))
        order = np.argsort(t_obs, kind="stable")
        k = 0
        half = 0.5 * model.dt

        def sample(limit: float) -> int:
            """Predict the readings stamped up to `limit` (not yet predicted) from the model as it
            is; returns the index past them."""
            j = k
            while j < len(order) and t_obs[order[j]] <= limit:
                j += 1
            if j > k:
                idx = order[k:j]
                left = 1.0 - self._released_fraction[min(self._since, self._w)]
                u = obs_fine[idx] @ model.values.ravel()
                predicted[idx] = u + left * (obs_ctrl[idx] @ self._pending) if left > 0 else u
            return j

        while model.t < t_end - half:
            k = sample(model.t + half)
            self._set_release()
            model.step(sprays)
            if self._since < self._w:
                self._since += 1
        if len(order):
            sample(math.inf)
        return predicted

    def _observation(self, pos: np.ndarray) -> tuple[sp.csr_matrix, sp.csr_matrix]:
        """H on the model grid and G = H * prolongation on the control grid, for these positions
        (the last layout is cached: static sensors reuse it every update)."""
        key = pos.tobytes()
        if self._layout is not None and self._layout[0] == key:
            return self._layout[1], self._layout[2]
        h = _bilinear_matrix(self.grid, pos)
        g = (h @ self._prolong).tocsr()
        self._layout = (key, h, g)
        self._gtg: np.ndarray | None = None
        self._factor = None
        return h, g

    def _prior_precision(self) -> np.ndarray:
        """Inverse of the prior correlation C: Matern-like, C ~ (I - l^2 Lap)^-2, unit diagonal."""
        c = self.control
        lx = _neumann_second_difference(c.nx + 1, c.hx)
        ly = _neumann_second_difference(c.ny + 1, c.hy)
        lap = sp.kron(sp.identity(c.ny + 1), lx) + sp.kron(ly, sp.identity(c.nx + 1))
        ell = self.correlation_length / math.sqrt(8.0)  # Matern nu = 1: range = sqrt(8) * ell
        a = (sp.identity(lap.shape[0]) - ell**2 * lap).toarray()
        q = a.T @ a
        cov = np.linalg.inv(q)
        s = np.sqrt(np.diag(cov))
        self._correlation = cov / s[:, None] / s[None, :]
        return q * s[:, None] * s[None, :]

    @staticmethod
    def _moved(p_f: np.ndarray, used: np.ndarray) -> bool:
        """Did the variances that matter (> 1e-4 of the largest) move by more than _REFACTOR (rms of
        the log ratio)? The innovations' own sampling noise moves single nodes by ~10 % each update."""
        big = np.maximum(p_f, used) > 1e-4 * p_f.max()
        return not big.any() or float(np.sqrt(np.mean(np.log(p_f[big] / used[big]) ** 2))) > _REFACTOR

    def _sigma_o(self) -> float:
        """The observation error sigma_o: the noise std, or a small fraction of the peak when exact."""
        if self.noise_std > 0:
            return self.noise_std
        return max(_EXACT_FRACTION * self._peak, 1e-12)

    def _analyse(self, values: np.ndarray, d: np.ndarray, g: sp.csr_matrix) -> None:
        """One analysis: the innovations gated (cropduster.estimator.robust), spread onto the control
        grid, sources and variances updated; a failed factorisation keeps the forecast."""
        r = self._sigma_o() ** 2
        gtg_full: np.ndarray | None = getattr(self, "_gtg", None)
        if gtg_full is None:
            gtg_full = self._gtg = (g.T @ g).toarray()
            self._gsum = np.asarray(g.sum(axis=0)).ravel()
        # the process noise is measured from innovations gated wide (Q_GATE std of the last
        # forecast: a plume that appears opens it within a few updates, one wild reading cannot)
        cap = self._peak**2 + r
        p_prev = np.minimum(self._p + self._q, cap) if self._excess_n else self._p
        # exact readings (noise 0): their scale is the batch's largest, else the first plume is gated shut
        r_wide = r if self.noise_std > 0 else max(r, float(np.max(np.abs(values))) ** 2)
        s_prev = forecast_std(g, p_prev, r_wide)
        wide = huber_gate(d, s_prev, _Q_GATE).d
        num = self._correlation @ (g.T @ (wide * wide - r))
        den = self._correlation @ self._gsum
        seen = den > 1e-3 * den.max()
        local = np.where(seen, num / np.where(seen, den, 1.0), float(np.mean(wide * wide) - r))
        if self._excess_n == 0:
            self._excess = local
        else:
            self._excess = (1 - _EMA) * self._excess + _EMA * local
        self._excess_n += 1
        q = np.maximum(self._excess - self._p, 1e-9 * r)
        self._q = q
        p_f = np.minimum(self._p + q, cap)
        # each reading's error: the noise plus the representation error measured where readings
        # conflict below the control grid's scale (self._rep, from the analysis residuals)
        r_i = r + g @ self._rep if self._rep_n else np.full(len(d), r)
        # readings declared exact (noise 0) have no noise scale to gate by: the batch's own is used
        gate = huber_gate(d, forecast_std(g, p_f, r_i if self.noise_std > 0 else np.maximum(r_i, r_wide)))
        self.gated = gate.downweighted
        accepted = values - d + gate.d  # the forecast plus the gated innovation
        d = gate.d
        # a clipped reading counts at most its own value, a wild forecast cannot raise the peak
        self._peak = max(self._peak, float(np.max(np.minimum(np.abs(accepted), np.abs(values)), initial=0.0)))
        f = self._factor
        if f is None or abs(math.log(r / f[1])) > _REFACTOR or self._moved(p_f, f[2]) or _moved_r(r_i, f[4]):
            dinv = 1.0 / np.sqrt(p_f)
            gtg = gtg_full / r if not self._rep_n else (g.T @ g.multiply(1.0 / r_i[:, None])).toarray()
            c = factorise(self._precision * dinv[:, None] * dinv[None, :] + gtg)
            if c is None:
                self._forecast_only(p_f)
                return
            p_a = _inverse_diagonal(c)
            p_a = np.clip(p_a, 0.0, p_f) if p_a is not None else p_f
            f = self._factor = (c, r, p_f, p_a, r_i)
        # a gain from nearby variances is still a valid (slightly suboptimal) gain; the variance
        # reduction it achieves is carried over node by node
        c, _, p_used, p_a_used, r_used = f
        dc = cho_solve((c, False), g.T @ (d / r_used), check_finite=False)
        if not np.all(np.isfinite(dc)):
            log.warning("estimator: analysis increment not finite; this update keeps the forecast")
            self._factor = None
            self._forecast_only(p_f)
            return
        # Desroziers: E[d_analysis d_forecast] = R; its excess over the noise is representation error
        # (readings declared exact, noise 0, carry their own floor instead: 0.1 % of the peak)
        if self.noise_std > 0:
            post = d - g @ dc
            agree = self._correlation @ (g.T @ (post * d - _REP_FLOOR * r))
            rep_local = np.maximum(np.where(seen, agree / np.where(seen, den, 1.0), 0.0), 0.0)
            self._rep = rep_local if self._rep_n == 0 else (1 - _EMA) * self._rep + _EMA * rep_local
            self._rep_n += 1
        reduction = 1.0 - p_a_used / p_used
        p_a = p_f * (1.0 - reduction)
        # the source rate that would move the density by the whole bound in one period is the most
        # it may hold (anti-windup, cropduster.estimator.robust)
        smax = self.bound / self._gain
        ds = reduction / (2.0 - reduction) * dc / self._gain
        source = self._source + ds if self._smooth is None else self._smooth @ (self._source + ds)
        self._source = np.clip(source, -smax, smax)
        left = 1.0 - self._released_fraction[min(self._since, self._w)]
        self._pending = left * self._pending + dc
        self._p = p_a
        self._since = 0
        self._source_fine = (self._prolong @ self._source).reshape(self.grid.shape)
        self._iau_fine = (self._prolong @ (self._pending / self._gain)).reshape(self.grid.shape)
        self._std = np.sqrt(self._prolong @ p_a).reshape(self.grid.shape)

    def _forecast_only(self, p_f: np.ndarray) -> None:
        """No analysis this update (its factorisation failed): the forecast stands, its variance grows."""
        self.fallbacks += 1
        self._p = p_f
        self._std = np.sqrt(self._prolong @ p_f).reshape(self.grid.shape)
