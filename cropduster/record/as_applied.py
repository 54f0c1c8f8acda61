"""The as-applied map: what each drone's pump put where, from its telemetry (not from the plan).

Each drone's track (GLOBAL_POSITION_INT, linear between samples, 20 Hz from the ArduPilot link)
and pump flow (SERVO_OUTPUT_RAW through the Job's FlowModel) are merged on the vehicle's clock.
A report gives the level the output has had since the previous report (`pump_changes`: at most
REPORT_REACH_S back), held until the next report that changes it. That is the emulator's pump (a
command landing between two physics steps sets the next step's flow, and each step's end reports
it) and the lockstep replay's; a real autopilot's output changed at some time in between, so a
level is credited at most one report interval early: 50 ms at the 20 Hz the links ask for, 0.3 m
at 6 m/s, within the cell-edge rounding below. Over
every interval with flow, the swath (a boom ``swath_m`` wide, square to the ground velocity the
vehicle reports; to the heading when hovering) sweeps the litres pumped: the interval is cut
into steps of at most ``SAMPLE_FRACTION`` x ``cell_m`` along the track, and each step's litres
are spread evenly over points as far apart across the boom.

With the Job's ``pattern`` "disc" (a sprayer whose deposit is a disc of diameter ``swath_m``
under it, as the emulator's and the field model's footprint, at any speed, hovering too) the
track's points are deposited unspread and the drone's deposit is convolved with that disc (on
the fine grid below); outside-field and no-spray litres are then counted per fine cell (0.5 m).

Points are deposited bilinearly (cloud-in-cell) on a grid ``SUBCELLS`` times finer than the map
and summed into the map's cells. So the map holds exactly the litres pumped (to rounding), a
uniform pass reads uniform to under 1 % in any direction, and the cell-edge rounding is this: a
cell holds the true deposit averaged over the cell grown by at most cell_m / SUBCELLS (0.5 m for
2 m cells) on each side, so no cell exceeds the highest true rate within that distance of it.
Outside-field and no-spray litres are counted per point against the polygons themselves (cells
wholly inside or outside decided once, points in cells an edge crosses tested one by one), so
they do not depend on the cell size.

With the Job's ``tank_l`` a drone pumps at most what its tank holds (full at the start, full
again after ``refill_s`` on the ground): a pump output left on once the tank is dry moves
nothing, and is counted as ``dry_l``, not litres.

Litres the map cannot place are counted, never dropped: ``unplaced_l`` (pumped over an interval
whose fixes are further apart than MAX_GROUND_SPEED_M_S allows, a position jump, or more than
MAX_GAP_S apart, a telemetry gap, through which the last reported pump output is held) and
``off_map_l`` (swept more than MAX_MARGIN_M past the field's bounding box; outside the field too).
Cells + off-map + unplaced = litres pumped.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import shapely
from shapely.geometry import LineString, Polygon
from shapely.ops import unary_union

from cropduster.record.flightlog import DroneLog
from cropduster.record.job import Job

__all__ = [
    "AppliedGrid",
    "DroneApplied",
    "AsApplied",
    "build_as_applied",
    "CELL_M",
    "pump_changes",
    "sorties",
]

CELL_M = 2.0  # the map's default cell edge (metres, field frame)
SUBCELLS = 4  # deposit grid cells per map cell edge
SAMPLE_FRACTION = 1.0 / (2 * SUBCELLS)  # point spacing along and across the boom, in map cells
MAX_GROUND_SPEED_M_S = 40.0  # faster between two fixes is a position jump, not a flight
MAX_GAP_S = 2.0  # longer between two fixes is a telemetry gap: where the litres went is unknown
MAX_MARGIN_M = 1000.0  # the map reaches this far past the field's bounding box, no farther
REPORT_REACH_S = 0.2  # a pump report's level reaches back to the previous report, no farther
MIN_TRACK_SPEED_M_S = 0.3  # slower than this, the reported velocity no longer gives the track
TAKEOFF_M, LANDED_M = 1.0, 0.5  # height above home (m) that makes a takeoff, and a landing


@dataclass(frozen=True, eq=False)
class AppliedGrid:
    """Litres per cell on a regular grid in the field frame: cell (row j, column i) spans
    x0 + i*cell .. x0 + (i+1)*cell east and y0 + j*cell .. north (row 0 the southernmost)."""

    x0_m: float
    y0_m: float
    cell_m: float
    litres: np.ndarray  # (ny, nx)

    @property
    def shape(self) -> tuple[int, int]:
        """(rows north, columns east)."""
        ny, nx = self.litres.shape
        return int(ny), int(nx)

    @property
    def l_ha(self) -> np.ndarray:
        """The applied rate of every cell (litres per hectare)."""
        rate: np.ndarray = self.litres * (1e4 / self.cell_m**2)
        return rate

    def cell_bounds(self, j: int, i: int) -> tuple[float, float, float, float]:
        """(minx, miny, maxx, maxy) of cell (j, i), metres."""
        x, y, c = self.x0_m + i * self.cell_m, self.y0_m + j * self.cell_m, self.cell_m
        return x, y, x + c, y + c

    def boxes(self) -> np.ndarray:
        """Every cell as a shapely box, shape (ny, nx)."""
        ny, nx = self.shape
        xs = self.x0_m + np.arange(nx) * self.cell_m
        ys = self.y0_m + np.arange(ny) * self.cell_m
        gx, gy = np.meshgrid(xs, ys)
        cells: np.ndarray = shapely.box(gx, gy, gx + self.cell_m, gy + self.cell_m)
        return cells


@dataclass
class DroneApplied:
    """One drone's share: litres pumped, sorties (takeoff-to-landing cycles), what fell outside
    the field and inside no-spray zones, the spray-on track (local metres), UTC span."""

    sysid: int
    litres: float = 0.0
    sorties: int = 0
    outside_field_l: float = 0.0
    no_spray_l: float = 0.0
    off_map_l: float = 0.0
    unplaced_l: float = 0.0
    dry_l: float = 0.0
    spray_tracks: list[np.ndarray] = field(default_factory=list)
    spray_start_wall_s: float | None = None
    spray_end_wall_s: float | None = None
    log_start_wall_s: float | None = None
    log_end_wall_s: float | None = None
    wind: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))


@dataclass
class AsApplied:
    """The whole job's map and figures (litres, or model amount: ``unit``)."""

    grid: AppliedGrid
    drones: list[DroneApplied]
    unit: str
    treated_area_ha: float
    treated: Polygon | shapely.MultiPolygon | None = None

    @property
    def total_l(self) -> float:
        """Litres pumped by every drone (on the map, off it and unplaced)."""
        return float(sum(d.litres for d in self.drones))

    @property
    def outside_field_l(self) -> float:
        """Litres that fell outside the field polygon."""
        return float(sum(d.outside_field_l for d in self.drones))

    @property
    def no_spray_l(self) -> float:
        """Litres that fell inside the no-spray zones."""
        return float(sum(d.no_spray_l for d in self.drones))

    @property
    def off_map_l(self) -> float:
        """Litres swept beyond the map (more than MAX_MARGIN_M past the field)."""
        return float(sum(d.off_map_l for d in self.drones))

    @property
    def unplaced_l(self) -> float:
        """Litres pumped across position jumps and telemetry gaps (not on the map)."""
        return float(sum(d.unplaced_l for d in self.drones))

    @property
    def max_l_ha(self) -> float:
        """The fullest cell's rate (L/ha)."""
        return float(self.grid.l_ha.max()) if self.grid.litres.size else 0.0

    @property
    def mean_l_ha(self) -> float:
        """Litres over the treated (swept) area."""
        return self.total_l / self.treated_area_ha if self.treated_area_ha > 0 else 0.0


def sorties(rel_alt_m: np.ndarray) -> int:
    """Takeoffs in a height-above-home series (hysteresis TAKEOFF_M / LANDED_M); a log that
    starts in the air counts that flight."""
    count, airborne = 0, False
    for h in rel_alt_m:
        if not airborne and h > TAKEOFF_M:
            airborne, count = True, count + 1
        elif airborne and h < LANDED_M:
            airborne = False
    return count


@dataclass(frozen=True, eq=False)
class _Sweep:
    """One drone's spraying intervals: start/end positions (k, 2), litres (k,), boom directions."""

    p0: np.ndarray
    p1: np.ndarray
    litres: np.ndarray  # swept (k,)
    unplaced_l: float  # pumped across position jumps and telemetry gaps
    across: np.ndarray  # unit vectors along the boom (k, 2)
    on: np.ndarray  # spraying per interval of the merged timeline (bool)
    pos: np.ndarray  # merged timeline positions (k+1, 2)
    wall: np.ndarray  # merged timeline wall stamps (k+1,)
    dry_l: float = 0.0  # the pump on with the tank empty (not litres: nothing flowed)


def _sweep(log: DroneLog, job: Job) -> _Sweep | None:
    """Merge positions and pump reports on the vehicle clock; litres per interval."""
    if len(log.t_s) < 2:
        return None
    en = np.array(
        [
            job.origin.to_enu(la, lo, al)[:2]
            for la, lo, al in zip(log.lat_deg, log.lon_deg, log.alt_m, strict=True)
        ],
        dtype=float,
    )
    t_pos = log.t_s
    pump_t = pump_changes(log.pump_t_s) if log.pump_sampled else log.pump_t_s
    inside = (pump_t > t_pos[0]) & (pump_t < t_pos[-1])
    t = np.union1d(t_pos, pump_t[inside])
    pos = np.column_stack([np.interp(t, t_pos, en[:, 0]), np.interp(t, t_pos, en[:, 1])])
    wall = np.interp(t, t_pos, log.wall_s)
    k = np.searchsorted(pump_t, t[:-1], side="right") - 1
    pwm = np.where(k >= 0, log.pump_pwm[np.maximum(k, 0)] if len(log.pump_pwm) else 0.0, 0.0)
    q = np.asarray(job.flow.per_second(pwm), dtype=float)
    dt = np.diff(t)
    litres = q * dt
    dry = _tank_limit(litres, t[:-1], np.interp(t[:-1], t_pos, log.rel_alt_m), job.tank_l, job.refill_s)
    # judged on the fixes around each interval (a pump report between two fixes splits it)
    fix = np.clip(np.searchsorted(t_pos, t[:-1], side="right") - 1, 0, len(t_pos) - 2)
    fix_dt = t_pos[fix + 1] - t_pos[fix]
    step = np.hypot(*(en[fix + 1] - en[fix]).T)
    jump = (step > MAX_GROUND_SPEED_M_S * np.maximum(fix_dt, 1e-3)) | (fix_dt > MAX_GAP_S)
    unplaced = float(litres[jump].sum())
    litres[jump] = 0.0
    on = litres > 0
    p0, p1 = pos[:-1][on], pos[1:][on]
    d = p1 - p0
    dist = np.hypot(d[:, 0], d[:, 1])
    # the boom lies square to the ground velocity the vehicle reports (smooth: a direction taken
    # from 1e-7 degree positions a few decimetres apart swings the boom's tips by decimetres);
    # slower than MIN_TRACK_SPEED_M_S, square to the segment flown, or when hovering to the heading
    mid = (t[:-1][on] + t[1:][on]) / 2
    vel = np.column_stack(
        [np.interp(mid, t_pos, log.vel_en_m_s[:, 0]), np.interp(mid, t_pos, log.vel_en_m_s[:, 1])]
    )
    last = np.clip(np.searchsorted(t_pos, mid, side="right") - 1, 0, len(t_pos) - 1)
    hdg = np.radians(np.nan_to_num(log.hdg_deg, nan=0.0)[last])  # the last report: no 359 -> 1 sweep
    moving = np.hypot(vel[:, 0], vel[:, 1]) > MIN_TRACK_SPEED_M_S
    along = np.where(
        moving[:, None], vel, np.where((dist > 1e-2)[:, None], d, np.column_stack([np.sin(hdg), np.cos(hdg)]))
    )
    along /= np.hypot(along[:, 0], along[:, 1])[:, None]
    across = np.column_stack([along[:, 1], -along[:, 0]])
    return _Sweep(p0, p1, litres[on], unplaced, across, on, pos, wall, dry)


def pump_changes(report_t_s: np.ndarray) -> np.ndarray:
    """The time each pump report's level is taken from: the previous report's, at most
    REPORT_REACH_S back (a longer silence is a gap the older level is held through); the first
    report's own time."""
    t = np.asarray(report_t_s, dtype=float).copy()
    t[1:] = np.maximum(t[:-1], t[1:] - REPORT_REACH_S)
    return t


def _tank_limit(
    litres: np.ndarray, t_s: np.ndarray, rel_alt_m: np.ndarray, tank_l: float | None, refill_s: float
) -> float:
    """Cut `litres` (per interval starting at `t_s`, in place) to what a tank of `tank_l` holds:
    full at the start, full again after `refill_s` on the ground (the crew's refill,
    vehicles.refill_s); returns the litres cut: pumped with the tank empty (the output still on,
    nothing flowing)."""
    if tank_l is None or not len(litres):
        return 0.0
    before = float(litres.sum())
    left, down_since = float(tank_l), None
    for k in range(len(litres)):
        if rel_alt_m[k] < LANDED_M:
            down_since = t_s[k] if down_since is None else down_since
            if t_s[k] - down_since >= refill_s:
                left = float(tank_l)
        else:
            down_since = None
        use = min(float(litres[k]), left)
        litres[k] = use
        left -= use
    return before - float(litres.sum())


def _disc_kernel(radius_m: float, h: float) -> np.ndarray:
    """A disc of `radius_m` on fine cells of edge `h` (cells whose centre is inside), summing to 1."""
    n = int(math.ceil(radius_m / h))
    c = (np.arange(-n, n + 1) * h) ** 2
    k = (c[None, :] + c[:, None] <= radius_m**2).astype(float)
    kernel: np.ndarray = k / k.sum()
    return kernel


def _disc_deposit(
    sub: np.ndarray, sw: _Sweep, job: Job, frame: AppliedGrid, classes: tuple[_Classifier, _Classifier]
) -> tuple[float, float, float]:
    """One drone's disc deposit added to `sub`: (off-map, outside-field, no-spray litres)."""
    from scipy.signal import fftconvolve

    h = frame.cell_m / SUBCELLS
    x, y, w = _points(sw, 0.0, frame.cell_m * SAMPLE_FRACTION)
    own = np.zeros_like(sub)
    off = _deposit(own, x, y, w, frame.x0_m, frame.y0_m, h)
    own = fftconvolve(own, _disc_kernel(job.swath_m / 2, h), mode="same")
    own[own < 1e-12 * max(float(own.max()), 0.0)] = 0.0  # the FFT's round-off, far from any disc
    sub += own
    js, is_ = np.nonzero(own > 0)
    cx, cy = frame.x0_m + (is_ + 0.5) * h, frame.y0_m + (js + 0.5) * h
    vals = own[js, is_]
    outside = float(vals[~classes[0].inside(cx, cy)].sum())
    zone = float(vals[classes[1].inside(cx, cy)].sum()) if job.no_spray else 0.0
    return off, outside, zone


def _points(sw: _Sweep, swath_m: float, step_m: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The sweep as weighted points (x, y, litres): steps along each interval x points across
    (one point, the track's, for a swath of 0)."""
    d = sw.p1 - sw.p0
    n = np.maximum(1, np.ceil(np.hypot(d[:, 0], d[:, 1]) / step_m)).astype(np.int64)
    idx = np.repeat(np.arange(len(n)), n)
    first = np.cumsum(n) - n
    frac = (np.arange(len(idx)) - first[idx] + 0.5) / n[idx]
    cx = sw.p0[idx, 0] + frac * d[idx, 0]
    cy = sw.p0[idx, 1] + frac * d[idx, 1]
    w = sw.litres[idx] / n[idx]
    if swath_m <= 0:
        return cx, cy, w
    m = max(1, math.ceil(swath_m / step_m))
    off = ((np.arange(m) + 0.5) / m - 0.5) * swath_m
    x = (cx[:, None] + off[None, :] * sw.across[idx, 0][:, None]).ravel()
    y = (cy[:, None] + off[None, :] * sw.across[idx, 1][:, None]).ravel()
    return x, y, np.repeat(w / m, m)


def _grid_frame(job: Job, sweeps: list[_Sweep], cell: float) -> tuple[float, float, int, int]:
    """Grid origin and size: the field's bounding box and every spraying position +- the swath,
    on cell edges counted from the field's south-west corner, with a cell of margin."""
    fx0, fy0, fx1, fy1 = job.field_polygon.bounds
    lo, hi = np.array([fx0, fy0]), np.array([fx1, fy1])
    reach = job.swath_m / 2 + cell
    for sw in sweeps:
        if len(sw.p0):
            pts = np.vstack([sw.p0, sw.p1])
            lo = np.minimum(lo, pts.min(axis=0) - reach)
            hi = np.maximum(hi, pts.max(axis=0) + reach)
    lo = np.maximum(lo, np.array([fx0, fy0]) - MAX_MARGIN_M)
    hi = np.minimum(hi, np.array([fx1, fy1]) + MAX_MARGIN_M)
    i0 = math.floor((lo[0] - fx0) / cell) - 1
    j0 = math.floor((lo[1] - fy0) / cell) - 1
    i1 = math.ceil((hi[0] - fx0) / cell) + 1
    j1 = math.ceil((hi[1] - fy0) / cell) + 1
    return fx0 + i0 * cell, fy0 + j0 * cell, i1 - i0, j1 - j0


class _Classifier:
    """Which points fall inside a polygon: cells wholly in or out are decided once; points in a
    cell the polygon's edge crosses are tested exactly."""

    def __init__(self, poly: object, grid: AppliedGrid) -> None:
        """Each cell's relation to ``poly`` on ``grid``: 0 outside, 1 inside, 2 on its edge."""
        self.poly = poly
        self.grid = grid
        if poly is None or shapely.is_empty(poly):
            self.state = np.zeros(grid.shape, dtype=np.int8)
            return
        shapely.prepare(poly)
        boxes = grid.boxes()
        self.state = np.where(
            shapely.contains(poly, boxes), 1, np.where(shapely.intersects(poly, boxes), 2, 0)
        ).astype(np.int8)

    def inside(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """True for the points (x, y, metres) inside the polygon."""
        g = self.grid
        ny, nx = g.shape
        i = np.clip(((x - g.x0_m) // g.cell_m).astype(np.int64), 0, nx - 1)
        j = np.clip(((y - g.y0_m) // g.cell_m).astype(np.int64), 0, ny - 1)
        s = self.state[j, i]
        out: np.ndarray = s == 1
        edge = s == 2
        if edge.any():
            out[edge] = shapely.contains_xy(self.poly, x[edge], y[edge])
        return out


def _deposit(
    sub: np.ndarray, x: np.ndarray, y: np.ndarray, w: np.ndarray, x0: float, y0: float, h: float
) -> float:
    """Cloud-in-cell: each point's weight to the four sub-cells around it, bilinearly; returns
    the weight of the points off the grid (not deposited)."""
    ny, nx = sub.shape
    fx, fy = (x - x0) / h - 0.5, (y - y0) / h - 0.5
    on = (fx >= 0) & (fx < nx - 1) & (fy >= 0) & (fy < ny - 1)
    off = float(w[~on].sum())
    if not on.all():
        fx, fy, w = fx[on], fy[on], w[on]
    i, j = np.floor(fx).astype(np.int64), np.floor(fy).astype(np.int64)
    ax, ay = fx - i, fy - j
    flat = sub.reshape(-1)
    for di, dj, wt in (
        (0, 0, (1 - ax) * (1 - ay)),
        (1, 0, ax * (1 - ay)),
        (0, 1, (1 - ax) * ay),
        (1, 1, ax * ay),
    ):
        flat += np.bincount((j + dj) * nx + (i + di), weights=w * wt, minlength=flat.size)
    return off


def build_as_applied(logs: list[DroneLog], job: Job, cell_m: float = CELL_M) -> AsApplied:
    """The as-applied map and each drone's figures from the drones' logs."""
    if not (math.isfinite(cell_m) and cell_m > 0):
        raise ValueError(f"cell_m = {cell_m!r}: must be a positive number of metres")
    sweeps = [_sweep(log, job) for log in logs]
    x0, y0, nx, ny = _grid_frame(job, [s for s in sweeps if s is not None], cell_m)
    h = cell_m / SUBCELLS
    sub = np.zeros((ny * SUBCELLS, nx * SUBCELLS))
    frame = AppliedGrid(x0, y0, cell_m, np.zeros((ny, nx)))
    in_field = _Classifier(job.field_polygon, frame)
    in_zone = _Classifier(unary_union(job.no_spray) if job.no_spray else None, frame)
    drones, lines = [], []
    for log, sw in zip(logs, sweeps, strict=True):
        d = DroneApplied(log.sysid, sorties=sorties(log.rel_alt_m), wind=log.wind)
        if len(log.wall_s):
            d.log_start_wall_s, d.log_end_wall_s = float(log.wall_s[0]), float(log.wall_s[-1])
        drones.append(d)
        if sw is None:
            continue
        d.unplaced_l, d.dry_l = sw.unplaced_l, sw.dry_l
        d.litres = float(sw.litres.sum()) + sw.unplaced_l
        if not len(sw.litres):
            continue
        if job.pattern == "disc":
            d.off_map_l, d.outside_field_l, d.no_spray_l = _disc_deposit(
                sub, sw, job, frame, (in_field, in_zone)
            )
        else:
            x, y, w = _points(sw, job.swath_m, cell_m * SAMPLE_FRACTION)
            d.off_map_l = _deposit(sub, x, y, w, x0, y0, h)
            d.outside_field_l = float(w[~in_field.inside(x, y)].sum())
            if job.no_spray:
                d.no_spray_l = float(w[in_zone.inside(x, y)].sum())
        d.spray_tracks = _runs(sw.pos, sw.on)
        on_wall = np.flatnonzero(sw.on)
        d.spray_start_wall_s, d.spray_end_wall_s = float(sw.wall[on_wall[0]]), float(sw.wall[on_wall[-1] + 1])
        lines += [LineString(r) for r in d.spray_tracks if len(r) >= 2]
    litres = sub.reshape(ny, SUBCELLS, nx, SUBCELLS).sum(axis=(1, 3))
    cap = "round" if job.pattern == "disc" else "flat"
    treated = unary_union([ln.buffer(job.swath_m / 2, cap_style=cap) for ln in lines]) if lines else None
    area = 0.0 if treated is None else treated.area / 1e4
    return AsApplied(AppliedGrid(x0, y0, cell_m, litres), drones, job.flow.unit, area, treated)


def _runs(pos: np.ndarray, on: np.ndarray) -> list[np.ndarray]:
    """The spray-on stretches of a timeline as polylines (each run's interval end points)."""
    out: list[np.ndarray] = []
    idx = np.flatnonzero(on)
    if not len(idx):
        return out
    breaks = np.flatnonzero(np.diff(idx) > 1)
    for a, b in zip(np.r_[0, breaks + 1], np.r_[breaks, len(idx) - 1], strict=True):
        out.append(pos[idx[a] : idx[b] + 2])
    return out
