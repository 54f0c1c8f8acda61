"""CVT coverage: Lloyd converges to known CVTs, energy never increases, inputs untouched, clipped
cells partition a non-convex region with generators inside, and the distributed variant
reaches exactly the centralized goals on the paper's 29 x 29 sensor mesh."""

from __future__ import annotations

import math

import numpy as np
import pytest
from shapely.geometry import Point, Polygon, box
from shapely.ops import unary_union

from cropduster.coverage import (
    Coverage,
    CoverageError,
    RadiusState,
    cell_centroids,
    distributed_lloyd,
    distributed_update,
    lloyd,
    voronoi_cells,
)

UNIT = box(0.0, 0.0, 1.0, 1.0)
L_SHAPE = Polygon([(0, 0), (1, 0), (1, 0.5), (0.5, 0.5), (0.5, 1), (0, 1)])
PAPER_DRONES = np.array([[0.33, 0.33], [0.33, 0.66], [0.66, 0.33], [0.66, 0.66]])


def _mesh(n: int, m: int | None = None, lo=0.0, hi=1.0) -> np.ndarray:
    """Cell midpoints of an n x m grid on [lo, hi]^2 (a uniform density, no point on a midline)."""
    m = n if m is None else m
    xs = lo + (hi - lo) * (np.arange(n) + 0.5) / n
    ys = lo + (hi - lo) * (np.arange(m) + 0.5) / m
    gx, gy = np.meshgrid(xs, ys)
    return np.column_stack([gx.ravel(), gy.ravel()])


def _paper_mesh() -> np.ndarray:
    k = np.arange(1, 30) / 30
    gx, gy = np.meshgrid(k, k)
    return np.column_stack([gx.ravel(), gy.ravel()])


def _peaked(pts: np.ndarray, centre=(0.8, 0.2), width=0.1, amp=20.0) -> np.ndarray:
    r2 = (pts[:, 0] - centre[0]) ** 2 + (pts[:, 1] - centre[1]) ** 2
    return amp * np.exp(-r2 / (2 * width**2))


def _brute_energy(pts, w, g):
    d2 = ((pts[:, None, :] - g[None, :, :]) ** 2).sum(axis=2)
    return float(np.sum(w * d2.min(axis=1)))


@pytest.mark.parametrize("region", [None, UNIT], ids=["no-region", "unit-square"])
@pytest.mark.parametrize("shift", [0.0, 0.05, -0.07])
def test_uniform_four_generators_reach_quarter_centres(region, shift):
    pts = _mesh(100)
    start = PAPER_DRONES + shift * np.array([[1, -1], [-1, 1], [1, 1], [-1, -1]])
    res = lloyd(pts, np.ones(len(pts)), start, region=region)
    assert res.converged
    truth = np.array([[0.25, 0.25], [0.25, 0.75], [0.75, 0.25], [0.75, 0.75]])
    np.testing.assert_allclose(res.generators, truth, atol=1e-3)
    # the assignment is each point's quadrant
    quadrant = 2 * (pts[:, 0] > 0.5) + (pts[:, 1] > 0.5)
    assert np.array_equal(res.assignment, quadrant)
    assert len(res.energy) == res.iterations + 1
    assert res.energy[-1] == pytest.approx(_brute_energy(pts, np.ones(len(pts)), res.generators))
    # cells tile the region, or without one the points' bounding box [0.005, 0.995]^2
    tiled = 1.0 if region is not None else 0.99**2
    assert sum(c.area for c in res.cells) == pytest.approx(tiled, abs=1e-12)


def test_centroids_are_density_weighted():
    # one cell, two points: the centroid is the weighted mean, not the midpoint of anything
    pts = np.array([[0.0, 0.0], [1.0, 0.0]])
    res = lloyd(pts, [3.0, 1.0], [[0.2, 0.5]], max_iter=1)
    np.testing.assert_allclose(res.generators, [[0.25, 0.0]], atol=1e-15)
    np.testing.assert_allclose(cell_centroids(pts, [1.0, 3.0], [[0.2, 0.5]]), [[0.75, 0.0]])


@pytest.mark.parametrize("region", [None, UNIT, L_SHAPE], ids=["none", "square", "L"])
def test_energy_never_increases(rng, region):
    for _ in range(5):
        pts = rng.uniform(0, 1, size=(600, 2))
        if region is not None:
            pts = pts[[region.covers(Point(p)) for p in pts]]
        w = rng.gamma(0.5, size=len(pts)) * (rng.uniform(size=len(pts)) < 0.7)
        g = rng.uniform(0, 1, size=(int(rng.integers(2, 9)), 2))
        res = lloyd(pts, w, g, region=region, tol=1e-10, max_iter=300)
        e = res.energy
        assert np.all(np.diff(e) <= 1e-12 * e[0]), np.diff(e).max()
        assert e[-1] == pytest.approx(_brute_energy(pts, w, res.generators), rel=1e-12)


def test_inputs_are_not_mutated(rng):
    pts = rng.uniform(0, 1, size=(300, 2))
    w = rng.uniform(-0.1, 1, size=300)  # includes negative (noisy) readings
    g = rng.uniform(0, 1, size=(5, 2))
    copies = [a.copy() for a in (pts, w, g)]
    res = lloyd(pts, w, g, region=L_SHAPE)
    step = distributed_update(pts, w, g, initial_radius=0.05, delta_r=0.02, region=L_SHAPE)
    dres = distributed_lloyd(pts, w, g, initial_radius=0.05, delta_r=0.02, region=L_SHAPE)
    for a, b in zip((pts, w, g), copies, strict=True):
        np.testing.assert_array_equal(a, b)
    assert not np.shares_memory(res.generators, g) and not np.shares_memory(step.goals, g)
    assert not np.shares_memory(dres.generators, g)
    state = step.state
    before = state.radius.copy()
    distributed_update(pts, w, g, state, initial_radius=0.05, delta_r=0.02)
    np.testing.assert_array_equal(state.radius, before)


def test_zero_weight_cell_keeps_its_generator():
    pts = _mesh(40)
    w = np.where(pts[:, 0] > 0.5, 1.0, 0.0)  # nothing in the west half
    g = np.array([[0.2, 0.3], [0.7, 0.3], [0.8, 0.8]])
    res = lloyd(pts, w, g, region=UNIT, max_iter=1)
    assert np.array_equal(res.generators[0], g[0])
    assert not np.array_equal(res.generators[1], g[1])


def test_l_shape_cells_partition_and_generators_stay_inside():
    pts = _mesh(60)
    pts = pts[[L_SHAPE.covers(Point(p)) for p in pts]]
    # pest on both arms' far ends: one cell spanning both has its centroid in the missing quadrant
    w = _peaked(pts, (0.9, 0.25), 0.08) + _peaked(pts, (0.25, 0.9), 0.08)
    raw = (w @ pts) / w.sum()
    assert not L_SHAPE.covers(Point(raw))  # the projection is really exercised
    one = lloyd(pts, w, [[0.2, 0.2]], region=L_SHAPE, max_iter=1)
    # nearest point of the L to (c, c) with c > 0.5 is on the re-entrant edges, distance c - 0.5
    gx, gy = one.generators[0]
    assert L_SHAPE.covers(Point(gx, gy))
    assert np.hypot(gx - raw[0], gy - raw[1]) == pytest.approx(raw[0] - 0.5, abs=1e-6)
    for n in (1, 2, 3, 5, 8):
        g0 = _mesh(3)[:n] * 0.5 + 0.05
        res = lloyd(pts, w, g0, region=L_SHAPE)
        assert all(L_SHAPE.covers(Point(p)) for p in res.generators)
        areas = [c.area for c in res.cells]
        assert len(areas) == n and sum(areas) == pytest.approx(L_SHAPE.area, abs=1e-9)
        union = unary_union(res.cells)
        assert union.symmetric_difference(L_SHAPE).area < 1e-9
        for i in range(n):
            for j in range(i + 1, n):
                assert res.cells[i].intersection(res.cells[j]).area < 1e-12
        # each cell is the set of region points nearest to its generator
        probe = pts[::7]
        owner = np.argmin(((probe[:, None] - res.generators[None]) ** 2).sum(axis=2), axis=1)
        for p, o in zip(probe, owner, strict=True):
            assert res.cells[o].buffer(1e-9).covers(Point(p))


def test_generators_outside_region_are_brought_in():
    pts = _mesh(20)
    res = lloyd(pts, np.ones(len(pts)), [[3.0, 0.5], [0.25, 0.25]], region=UNIT, max_iter=0)
    assert res.iterations == 0 and UNIT.covers(Point(res.generators[0]))
    assert res.generators[0][0] == pytest.approx(1.0, abs=1e-6)


def test_voronoi_cells_without_region_tile_the_box():
    g = np.array([[0.1, 0.1], [0.9, 0.2], [0.5, 0.8], [0.4, 0.4]])
    cells = voronoi_cells(g, bounds=(0.0, 0.0, 1.0, 1.0))
    assert sum(c.area for c in cells) == pytest.approx(1.0, abs=1e-12)
    for i, c in enumerate(cells):
        assert c.covers(Point(g[i]))


# ----------------------------------------------------------------------------- distributed
@pytest.mark.parametrize("case", ["paper", "clustered", "random", "uniform-ties"])
def test_distributed_equals_centralized_on_paper_mesh(rng, case):
    pts = _paper_mesh()
    w = np.ones(len(pts)) if case == "uniform-ties" else _peaked(pts)
    if case in ("paper", "uniform-ties"):
        g = PAPER_DRONES.copy()
    elif case == "clustered":
        g = np.array([[0.7, 0.3], [0.75, 0.25], [0.8, 0.3], [0.72, 0.15]])
    else:
        g = rng.uniform(0.05, 0.95, size=(4, 2))
    cov = Coverage(
        count=len(g), distributed=True, initial_radius=0.05, delta_r=0.02, region=UNIT, max_iter=1, tol=0.0
    )
    # a sequence of goal updates with the radius state carried: drones move halfway each time
    for _ in range(12):
        goals, _read = cov.goals(pts, w, g)
        (step,) = cov.last.steps
        central = cell_centroids(pts, w, g, region=UNIT)
        np.testing.assert_allclose(goals, central, rtol=0, atol=1e-6 * 1.0)
        assert np.array_equal(step.assignment, lloyd(pts, w, g, max_iter=0).assignment)
        assert np.array_equal(cov.state.radius, step.state.radius)  # carried to the next one
        g = g + 0.5 * (goals - g)
    full_c = lloyd(pts, w, PAPER_DRONES, region=UNIT, tol=1e-9)
    full_d = distributed_lloyd(pts, w, PAPER_DRONES, region=UNIT, initial_radius=0.05, delta_r=0.02, tol=1e-9)
    np.testing.assert_allclose(full_d.generators, full_c.generators, rtol=0, atol=1e-6)
    assert full_d.iterations == full_c.iterations
    np.testing.assert_allclose(full_d.energy, full_c.energy, rtol=1e-12)


def test_coverage_keeps_the_radius_of_a_drone_that_sits_an_update_out():
    """Only the members get goals; a drone out of the coverage keeps its R_i for when it
    rejoins, and reads nothing meanwhile."""
    pts = _paper_mesh()
    w = _peaked(pts)
    cov = Coverage(
        count=4, distributed=True, initial_radius=0.05, delta_r=0.02, region=UNIT, max_iter=1, tol=0.0
    )
    cov.goals(pts, w, PAPER_DRONES)
    before = cov.state.radius.copy()
    members = np.array([True, True, False, True])
    goals, read = cov.goals(pts, w, PAPER_DRONES, members)
    assert goals.shape == (3, 2) and read[2] == 0 and np.all(read[members] > 0)
    assert cov.state.radius[2] == before[2]
    # the members' goals are their cells' centroids among the members only
    want = cell_centroids(pts, w, PAPER_DRONES[members], region=UNIT)
    np.testing.assert_allclose(goals, want, rtol=0, atol=1e-6)


def test_paper_rule_as_printed_can_stop_early():
    """Why the default rule is "exact": with R_0 = 0.05 on the 1/30 mesh, drone 1 sees only its
    4 nearest sensors, all in its cell, and 0.05 > 2 x 0.024 stops the paper's doubling."""
    pts = _paper_mesh()
    w = _peaked(pts)
    g = np.array([[0.7, 0.3], [0.75, 0.25], [0.8, 0.3], [0.72, 0.15]])
    paper = distributed_update(pts, w, g, initial_radius=0.05, delta_r=0.02, rule="paper")
    exact = distributed_update(pts, w, g, initial_radius=0.05, delta_r=0.02)
    central = cell_centroids(pts, w, g)
    assert paper.sensors_read[1] == 4 and paper.rounds[1] == 1
    assert np.max(np.abs(paper.goals[1] - central[1])) > 1e-2
    np.testing.assert_allclose(exact.goals, central, rtol=0, atol=1e-6)


def test_distributed_radius_rule_and_communication_cost(rng):
    pts = _paper_mesh()
    w = _peaked(pts) + 0.01
    g = _mesh(4) * 0.9 + 0.05  # 16 drones: cells are small, radii stay local
    step = distributed_update(pts, w, g, initial_radius=0.03, delta_r=0.01, region=UNIT)
    central = cell_centroids(pts, w, g, region=UNIT)
    np.testing.assert_allclose(step.goals, central, rtol=0, atol=1e-6)
    for i in range(len(g)):
        mine = pts[step.assignment == i]
        d_i = np.max(np.hypot(*(mine - g[i]).T))
        r = step.radius[i]
        assert r > 2 * d_i  # the stopping rule
        k = step.rounds[i] - 1
        assert r == pytest.approx(0.03 * 2**k) and (k == 0 or r / 2 <= 2 * d_i + 1e-12)
        # the sensors it read are exactly those within its radius
        assert step.sensors_read[i] == np.sum(np.hypot(*(pts - g[i]).T) <= r)
    assert step.sensors_read.max() < len(pts)  # local: nobody needed every sensor
    # shrink by delta_r after 3 updates without doubling (never below the initial radius)
    st = step.state
    radii = [st.radius.copy()]
    for _ in range(3):
        nxt = distributed_update(pts, w, g, st, initial_radius=0.03, delta_r=0.01)
        st = nxt.state
        radii.append(st.radius.copy())
        np.testing.assert_allclose(nxt.goals, cell_centroids(pts, w, g), atol=1e-6)
    np.testing.assert_allclose(radii[1], radii[0])
    np.testing.assert_allclose(radii[2], radii[0])
    np.testing.assert_allclose(radii[3], np.maximum(radii[0] - 0.01, 0.03))


def test_distributed_state_is_carried_and_validated():
    pts = _paper_mesh()
    w = _peaked(pts)
    state = RadiusState.initial(4, 2.0)
    step = distributed_update(pts, w, PAPER_DRONES, state, initial_radius=0.05, delta_r=0.02)
    assert np.all(step.rounds == 1) and np.all(step.radius == 2.0)
    with pytest.raises(CoverageError):
        distributed_update(pts, w, PAPER_DRONES[:3], state, initial_radius=0.05, delta_r=0.02)
    with pytest.raises(CoverageError):
        RadiusState.initial(4, 0.0)


@pytest.mark.parametrize(
    "args",
    [
        (np.zeros((3, 3)), np.ones(3), [[0.0, 0.0]]),
        (np.zeros((3, 2)), np.ones(2), [[0.0, 0.0]]),
        (np.zeros((3, 2)), [1.0, np.nan, 1.0], [[0.0, 0.0]]),
        (np.zeros((3, 2)), np.ones(3), np.zeros((0, 2))),
        ([[0.0, np.inf], [0.0, 0.0]], np.ones(2), [[0.0, 0.0]]),
    ],
)
def test_bad_input_is_rejected(args):
    with pytest.raises(CoverageError):
        lloyd(*args)
    assert issubclass(CoverageError, ValueError)


@pytest.mark.parametrize("name", ["paper-example-1", "paper-example-2"])
def test_distributed_equals_centralized_on_the_paper_examples(name):
    """Readings of the real Example I/II fields (uncontrolled, t = 0.5) as the density."""
    from pathlib import Path

    from cropduster.config import load_mission
    from cropduster.scenario import build_field_model, sensor_positions_model

    mission = load_mission(Path(__file__).resolve().parents[2] / "missions" / f"{name}.toml")
    fm = build_field_model(mission)
    fm.advance(0.5)
    pts = sensor_positions_model(mission)
    w = fm.sample(pts)
    c = mission.control
    full_c = lloyd(pts, w, mission.vehicles.initial_m, region=UNIT, tol=1e-9)
    full_d = distributed_lloyd(
        pts,
        w,
        mission.vehicles.initial_m,
        region=UNIT,
        tol=1e-9,
        initial_radius=c.initial_radius_m,
        delta_r=c.delta_r_m,
    )
    assert full_c.converged and full_d.converged
    scale = np.max(np.abs(full_c.generators))
    assert np.max(np.abs(full_d.generators - full_c.generators)) <= 1e-6 * scale
    # the goals are pulled towards the source
    src = np.array(mission.sources[0].position(0.0))
    start = np.linalg.norm(mission.vehicles.initial_m - src, axis=1).min()
    assert np.linalg.norm(full_c.generators - src, axis=1).min() < start


# ----------------------------------------------------------------------------- compiled paths
SHAPES = [
    L_SHAPE,
    Polygon([(0, 0), (1, 0), (1, 1), (0.6, 0.3), (0, 1)], [[(0.1, 0.1), (0.3, 0.1), (0.3, 0.2), (0.1, 0.2)]]),
    unary_union([box(0, 0, 0.45, 0.45), box(0.5, 0.5, 1, 1)]),
]


@pytest.mark.parametrize("region", SHAPES, ids=["L", "notch-with-hole", "two-parts"])
def test_surely_inside_never_claims_what_shapely_does_not_cover(region, rng):
    """The compiled inside test may doubt, never err: every point it calls inside, shapely
    covers, and no point on the boundary is called inside (it decides most interior points)."""
    import shapely

    from cropduster.coverage.cells import region_edges
    from cropduster.coverage.kernels import surely_inside

    edges = region_edges(region)
    pts = rng.uniform(-0.1, 1.1, (20_000, 2))
    sure = surely_inside(pts, edges, 1e-7)
    covered = shapely.covers(region, shapely.points(pts))
    assert not np.any(sure & ~covered)
    assert sure.sum() >= 0.99 * covered.sum()
    rim = np.array(
        [region.boundary.interpolate(t, normalized=True).coords[0] for t in np.linspace(0, 1, 400)]
    )
    assert not surely_inside(rim, edges, 1e-7).any()


@pytest.mark.parametrize("region", [None, UNIT, *SHAPES], ids=["none", "unit", "L", "notch", "parts"])
@pytest.mark.parametrize("n", [1, 5, 16])
def test_compiled_lloyd_equals_the_generic_loop(region, n, rng):
    """lloyd's compiled loop gives the generic `iterate` loop's generators and assignment
    bit for bit (and its energies to round-off), also where centroids leave a non-convex
    region and shapely projects them."""
    from cropduster.coverage.cells import centroids, region_edges
    from cropduster.coverage.centralized import iterate, iterate_compiled
    from cropduster.coverage.inputs import problem_size

    pts = rng.uniform(0, 1, (2000, 2))
    w = _peaked(pts, centre=tuple(rng.uniform(0.2, 0.8, 2)), width=0.15) ** 2
    g0 = rng.uniform(0.05, 0.95, (n, 2))
    size = problem_size(pts, g0, region)
    edges = region_edges(region)
    for max_iter in (0, 2, 300):
        a = iterate(
            pts,
            w,
            g0,
            lambda g, asg: centroids(pts, w, g, asg, region, size, edges),
            region,
            size,
            tol=1e-6,
            max_iter=max_iter,
        )
        b = iterate_compiled(pts, w, g0, region, size, tol=1e-6, max_iter=max_iter)
        assert np.array_equal(a[0], b[0]) and np.array_equal(a[1], b[1])
        assert a[3:] == b[3:]
        np.testing.assert_allclose(a[2], b[2], rtol=1e-12)


def test_column_bounds_are_numpys_axis_reductions(rng):
    """column_bounds gives xy.min(axis=0) and xy.max(axis=0) exactly, and problem_size the
    bounding-box diagonal of points, generators and region (hand-computed here)."""
    from shapely.geometry import box

    from cropduster.coverage.inputs import column_bounds, problem_size

    for n in (1, 2, 7, 905):
        xy = rng.normal(0, 50, (n, 2))
        lo, hi = column_bounds(xy)
        assert np.array_equal(lo, xy.min(axis=0)) and np.array_equal(hi, xy.max(axis=0))
    pts = np.array([[0.0, 0.0], [3.0, 1.0]])
    g = np.array([[1.0, 4.0]])
    assert problem_size(pts, g, None) == 5.0  # span 3 x 4
    assert problem_size(pts, g, box(-3.0, 0.0, 1.0, 2.0)) == math.hypot(6.0, 4.0)
