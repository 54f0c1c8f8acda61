"""Mission files: the shipped missions load with the values they state and survive a round trip;
every kind of malformed input gives a one-line ConfigError that names the key path."""

from __future__ import annotations

import json
import math
import pickle
import tomllib
from pathlib import Path

import numpy as np
import pytest
from shapely.geometry import Point

from cropduster.config import (
    ConfigError,
    Mission,
    ModelSpec,
    SensorSpec,
    SourceSpec,
    load_mission,
    loads_mission,
    mission_from_dict,
    parse_override,
)
from cropduster.geo import GeoOrigin

MISSIONS = Path(__file__).resolve().parents[2] / "missions"
EX1 = MISSIONS / "paper-example-1.toml"
EX2 = MISSIONS / "paper-example-2.toml"
DEMO = MISSIONS / "demo-field.toml"
PAPER_DRONES = [[0.33, 0.33], [0.33, 0.66], [0.66, 0.33], [0.66, 0.66]]


def _same(a, b) -> None:
    """Two missions describe the same thing (compared field by field)."""
    assert a.name == b.name and a.description == b.description
    assert a.field.polygon.equals_exact(b.field.polygon, 1e-9)
    assert len(a.field.no_spray) == len(b.field.no_spray)
    for za, zb in zip(a.field.no_spray, b.field.no_spray, strict=True):
        assert za.equals_exact(zb, 1e-9)
    assert (a.field.scale_m, a.field.time_scale_s, a.field.origin) == (
        b.field.scale_m,
        b.field.time_scale_s,
        b.field.origin,
    )
    assert a.model == b.model
    assert len(a.sources) == len(b.sources)
    for sa, sb in zip(a.sources, b.sources, strict=True):
        for t in (0.0, 0.3, 1.7, 5.0):
            assert sa.position(t) == sb.position(t) and sa.rate(t) == sb.rate(t)
    np.testing.assert_array_equal(a.sensors.positions_m, b.sensors.positions_m)
    for name in ("noise_std", "period_s", "collocated", "mesh"):
        assert getattr(a.sensors, name) == getattr(b.sensors, name)
    np.testing.assert_array_equal(a.vehicles.initial_m, b.vehicles.initial_m)
    for name in (
        "count",
        "order",
        "kp",
        "kv",
        "max_speed_m_s",
        "max_accel_m_s2",
        "spray_max_rate",
        "payload",
        "footprint_radius_m",
        "altitude_m",
        "pump_servo",
        "link_loss_action",
        "gcs_failsafe_timeout_s",
        "pump_method",
    ):
        assert getattr(a.vehicles, name) == getattr(b.vehicles, name)
    if a.vehicles.paths_m is None:
        assert b.vehicles.paths_m is None
    else:
        assert len(a.vehicles.paths_m) == len(b.vehicles.paths_m)
        for pa, pb in zip(a.vehicles.paths_m, b.vehicles.paths_m, strict=True):
            np.testing.assert_array_equal(pa, pb)
    for name in (
        "law",
        "start_s",
        "goal_period_s",
        "coverage",
        "initial_radius_m",
        "delta_r_m",
        "swath_m",
        "motion",
        "radius_rule",
    ):
        assert getattr(a.control, name) == getattr(b.control, name)
    assert dict(a.control.params) == dict(b.control.params)
    assert a.run == b.run


@pytest.mark.parametrize("path", [EX1, EX2, DEMO], ids=lambda p: p.stem)
def test_round_trip(path, tmp_path):
    m = load_mission(path)
    text = m.to_toml()
    copy = tmp_path / path.name
    copy.write_text(text)
    again = load_mission(copy)
    _same(m, again)
    assert again.to_toml() == text


def test_missions_pickle_for_worker_processes():
    m = load_mission(EX1, ("sources[0].rate={form='pulse', amplitude=2.0, start=0.5, stop=1.0}",))
    again = pickle.loads(pickle.dumps(m))
    _same(m, again)
    assert again.to_toml() == m.to_toml()
    with pytest.raises(TypeError):
        m.raw["model"]["alpha"] = 0.9  # the raw tree is read-only too
    # ... and can seed a variant
    variant = mission_from_dict(m.raw, base=EX1.parent, overrides=("model.alpha=0.9",))
    assert variant.model.alpha == 0.9 and m.model.alpha == 0.7


def test_example_1_is_the_papers():
    m = load_mission(EX1)
    assert m.model.alpha == 0.7 and m.model.beta == 2.0 and m.model.diffusivity == 0.01
    assert m.model.boundary.kind == "neumann" and m.model.boundary.flux == 0.0
    assert m.model.dt == 0.002 and m.run.t_end_s == 6.0
    assert m.field.scale_m == 1.0 and m.field.time_scale_s == 1.0
    assert m.field.polygon.area == pytest.approx(1.0, abs=1e-15)
    assert (m.field.width, m.field.height) == (1.0, 1.0)
    (src,) = m.sources
    assert src.position(0.0) == (0.8, 0.2) and src.position(3.0) == (0.8, 0.2)
    for t in (0.0, 0.5, 2.0, 6.0):
        assert src.rate(t) == pytest.approx(20 * math.exp(-t), rel=1e-15)
    np.testing.assert_array_equal(m.vehicles.initial_m, PAPER_DRONES)
    assert (m.vehicles.count, m.vehicles.order, m.vehicles.kp, m.vehicles.kv) == (4, 2, 6.0, 1.0)
    assert m.vehicles.payload == 8.0
    assert m.control.law == "original" and "k" in m.control.params
    assert (m.control.start_s, m.control.goal_period_s) == (0.4, 0.1)
    # 29 x 29 sensors at k/30 (the paper's mesh in (0, 1)^2), x fastest
    k = np.arange(1, 30) / 30
    gx, gy = np.meshgrid(k, k, indexing="xy")
    np.testing.assert_allclose(
        m.sensors.positions_m, np.column_stack([gx.ravel(), gy.ravel()]), rtol=0, atol=1e-15
    )
    # the documented grid choice: every sensor and the source lie on a grid node
    nodes = m.sensors.positions_m * m.model.nx
    np.testing.assert_allclose(nodes, np.round(nodes), atol=1e-9)
    assert np.allclose(np.array(src.position(0)) * m.model.nx % 1, 0, atol=1e-9)


def test_example_2_is_the_papers():
    m1, m2 = load_mission(EX1), load_mission(EX2)
    assert m2.model.beta == 1.7 and m2.model.alpha == 1.0 and m2.model.diffusivity == 0.01
    assert m2.model.boundary.kind == "dirichlet" and m2.model.boundary.value == 0.0
    assert m2.sources[0].position(1.0) == (0.75, 0.35)
    assert m2.sources[0].rate(1.0) == pytest.approx(20 * math.exp(-1.0), rel=1e-15)
    assert m2.run.t_end_s == 4.0
    np.testing.assert_array_equal(m2.vehicles.initial_m, m1.vehicles.initial_m)
    np.testing.assert_array_equal(m2.sensors.positions_m, m1.sensors.positions_m)


def _haversine_m(lon1, lat1, lon2, lat2):
    r = 6371008.8
    p1, p2 = math.radians(lat1), math.radians(lat2)
    a = (
        math.sin((p2 - p1) / 2) ** 2
        + math.cos(p1) * math.cos(p2) * math.sin(math.radians(lon2 - lon1) / 2) ** 2
    )
    return 2 * r * math.asin(math.sqrt(a))


def test_demo_field_geometry():
    m = load_mission(DEMO)
    f = m.field
    assert isinstance(f.origin, GeoOrigin)
    # edge lengths in local metres agree with great-circle distances of the GeoJSON vertices
    doc = json.loads((MISSIONS / "fields" / "demo-field.geojson").read_text())
    ring = doc["features"][0]["geometry"]["coordinates"][0]
    local = [np.array(f.origin.to_enu(lat, lon, f.origin.alt_m)[:2]) for lon, lat in ring]
    for (a, b), (pa, pb) in zip(
        zip(ring[:-1], ring[1:], strict=True), zip(local[:-1], local[1:], strict=True), strict=True
    ):
        d_geo = _haversine_m(a[0], a[1], b[0], b[1])
        assert np.linalg.norm(pb - pa) == pytest.approx(d_geo, rel=3e-3)
    minx, miny, maxx, maxy = f.polygon.bounds
    assert 190 < maxx - minx < 215 and 140 < maxy - miny < 160  # ~200 m x 150 m
    # the farmstead inside, and the pond north of the field grown by product.water_buffer_m into it
    assert len(f.no_spray) == 2 and f.polygon.contains(f.no_spray[0])
    assert f.no_spray[1].intersects(f.polygon) and not f.polygon.contains(f.no_spray[1])
    # ~10-minute flight covering the paper's 6 model time units
    assert m.run.t_end_s == 600.0 and m.t_end_model == pytest.approx(6.0)
    # model frame: bounding box -> [0, W] x [0, H]; to_metres inverts to_model
    corners = np.array([[minx, miny], [maxx, maxy]])
    np.testing.assert_allclose(f.to_model(corners), [[0, 0], [f.width, f.height]], atol=1e-12)
    pts = np.random.default_rng(3).uniform(-50, 250, size=(5, 7, 2))
    np.testing.assert_allclose(f.to_metres(f.to_model(pts)), pts, atol=1e-9)
    assert f.polygon_model().area == pytest.approx(f.polygon.area / f.scale_m**2, rel=1e-12)
    assert all(f.polygon.covers(Point(p)) for p in m.sensors.positions_m)
    assert m.sensors.count > 100


def test_overrides_apply_before_validation():
    m = load_mission(
        EX1,
        overrides=(
            "model.alpha=0.8",
            "control.law=lawnmower",
            "sources[0].rate='5*t'",
            "vehicles.kp = 3",
            "run.outputs=['summary.json']",
            "model.boundary={kind='robin', c1=0.0, c2=-0.5}",
        ),
    )
    assert m.model.alpha == 0.8 and m.control.law == "lawnmower" and m.vehicles.kp == 3.0
    assert m.sources[0].rate(2.0) == 10.0
    assert m.run.outputs == ("summary.json",)
    assert (m.model.boundary.kind, m.model.boundary.c1, m.model.boundary.c2) == ("robin", 0.0, -0.5)
    # the file on disk is unchanged by overrides
    assert load_mission(EX1).model.alpha == 0.7
    assert parse_override("a.b=1e-3") == ("a.b", 1e-3)
    assert parse_override("a.b=true") == ("a.b", True)
    assert parse_override('sources.0.rate="t"') == ("sources.0.rate", "t")


def test_moving_source_and_named_rates():
    m = load_mission(
        EX1,
        overrides=(
            "sources[0]={path=[[0.0, 0.2, 0.2], [1.0, 0.6, 0.2], [3.0, 0.6, 0.8]], "
            "rate={form='exp_decay', amplitude=4.0, decay=0.5}}",
        ),
    )
    (s,) = m.sources
    assert s.moving
    assert s.position(-1.0) == (0.2, 0.2) and s.position(0.5) == pytest.approx((0.4, 0.2))
    assert s.position(2.0) == pytest.approx((0.6, 0.5)) and s.position(9.0) == (0.6, 0.8)
    assert s.rate(2.0) == pytest.approx(4.0 * math.exp(-1.0))
    m = load_mission(EX1, overrides=("sources[0].rate={form='pulse', amplitude=3.0, start=1.0, stop=2.0}",))
    assert [m.sources[0].rate(t) for t in (0.5, 1.0, 1.5, 2.0)] == [0.0, 3.0, 3.0, 0.0]


def test_time_and_length_scales_convert_source_paths(tmp_path):
    m = load_mission(
        DEMO, overrides=("sources[0]={path=[[0.0, 100.0, 50.0], [200.0, 120.0, 50.0]], rate='1'}",)
    )
    f = m.field
    # 100 s = 1 model time unit on the demo field; halfway along the path at 100 s
    x, y = m.sources[0].position(1.0)
    np.testing.assert_allclose(f.to_metres([x, y]), [110.0, 50.0], atol=1e-9)


PATHS = (
    "[[[0.1, 0.1], [0.9, 0.1]], [[0.2, 0.5]], [[0.5, 0.5], [0.5, 0.9], [0.1, 0.9]], [[1.0, 1.0], [0.0, 0.0]]]"
)


def test_motion_paths_and_radius_rule(tmp_path):
    m = load_mission(EX1)
    assert (m.control.motion, m.control.radius_rule, m.vehicles.paths_m) == ("cvt", "exact", None)
    m = load_mission(EX1, ("control.motion='path'", f"vehicles.paths_m={PATHS}", "control.radius_rule=paper"))
    assert (m.control.motion, m.control.radius_rule) == ("path", "paper")
    paths = m.vehicles.paths_m
    assert isinstance(paths, tuple) and len(paths) == m.vehicles.count
    expected = [
        [[0.1, 0.1], [0.9, 0.1]],
        [[0.2, 0.5]],
        [[0.5, 0.5], [0.5, 0.9], [0.1, 0.9]],
        [[1.0, 1.0], [0.0, 0.0]],  # on the boundary counts as inside
    ]
    for got, want in zip(paths, expected, strict=True):
        assert got.shape == (len(want), 2)
        np.testing.assert_array_equal(got, want)
        with pytest.raises(ValueError):
            got[0, 0] = 0.5  # read-only
    # survives a TOML round trip and pickling
    copy = tmp_path / "m.toml"
    copy.write_text(m.to_toml())
    _same(m, load_mission(copy))
    _same(m, pickle.loads(pickle.dumps(m)))
    # paths on a metre-scale field are metres, checked against the real polygon
    demo = load_mission(DEMO)
    minx, miny, maxx, maxy = demo.field.polygon.bounds
    n = demo.vehicles.count
    corner = f"[[{minx - 1.0}, {miny - 1.0}]]"
    with pytest.raises(ConfigError) as info:
        load_mission(DEMO, (f"vehicles.paths_m=[{', '.join([corner] * n)}]",))
    assert info.value.key == "vehicles.paths_m[0][0]" and "outside" in info.value.reason


def test_errors_show_values_as_written_in_the_file():
    # the demo field: 100 s per model time unit, metres != model units. The specs check the
    # converted path; the error still shows seconds and metres under the key the file used.
    with pytest.raises(ConfigError) as info:
        load_mission(DEMO, ("sources[0]={path=[[10.0, 100.0, 50.0], [5, 120.0, 50.0]], rate='1'}",))
    assert (info.value.key, info.value.value) == (
        "sources[0].path",
        [[10.0, 100.0, 50.0], [5.0, 120.0, 50.0]],
    )
    assert info.value.reason == "times must increase"
    with pytest.raises(ConfigError) as info:
        load_mission(DEMO, ("sources[0]={position_m=[-100, 50], rate='1'}",))
    assert (info.value.key, info.value.value) == ("sources[0].position_m", [-100, 50])
    # two no-spray zones, the second outside: its own index and vertices
    far = "[[1000.0, 1000.0], [1001.0, 1000.0], [1001.0, 1001.0]]"
    with pytest.raises(ConfigError) as info:
        load_mission(DEMO, (f"field.no_spray_m=[[[10.0, 10.0], [20.0, 10.0], [20.0, 20.0]], {far}]",))
    assert info.value.key == "field.no_spray_m[1]" and info.value.value == json.loads(far)


@pytest.mark.parametrize(
    "table,known",
    [
        (
            "vehicles",
            "altitude_m, count, droplet, fence_margin_m, flow_calibration, footprint_radius_m, "
            "gcs_failsafe_timeout_s, initial_m, kp, kv, link_loss_action, link_timeout_s, "
            "max_accel_m_s2, max_speed_m_s, max_start_distance_m, max_wind_m_s, min_separation_m, "
            "min_spray_alt_m, "
            "order, paths_m, payload, pump_method, pump_servo, refill_below, refill_s, spray_max_rate, "
            "spray_overhang_m, spray_pattern, swath_m, tank_l",
        ),
        (
            "control",
            "coverage, delta_r_m, estimator, goal_period_s, initial_radius_m, law, max_dose, motion, "
            "params, radius_rule, start_s, swath_m",
        ),
        ("refill", "station_m, stations, refill_s, queue, wait, stagger"),
        ("model", "alpha, beta, boundary, diffusivity, dt, history, initial, nx, ny, tolerance"),
        ("run", "at_end, max_memory_mb, max_steps, outputs, seed, t_end_s"),
        (
            "sensors",
            "clock_tolerance_s, collocated, keys, max_age_s, max_clock_step_s, max_value, mesh, "
            "noise_std, period_s, position_tolerance_m",
        ),
    ],
)
def test_unknown_key_lists_every_known_key(table, known):
    # also the keys the file leaves out
    with pytest.raises(ConfigError) as info:
        load_mission(EX1, (f"{table}.zzz=1",))
    assert info.value.key == f"{table}.zzz" and info.value.reason == f"unknown key (known here: {known})"


def test_mission_built_directly_checks_positions():
    m = load_mission(EX1)
    outside = SourceSpec(np.array([[0.0, 1.5, 0.5]]), 1.0)
    with pytest.raises(ConfigError) as info:
        Mission(m.name, m.field, m.model, (outside,), m.sensors, m.vehicles, m.control, m.run)
    assert info.value.key == "sources[0].path" and "outside" in info.value.reason
    far = SensorSpec(np.array([[0.5, 0.5], [0.5, 1.2]]))
    with pytest.raises(ConfigError) as info:
        Mission(m.name, m.field, m.model, m.sources, far, m.vehicles, m.control, m.run)
    assert (info.value.key, info.value.value) == ("sensors.positions[1]", [0.5, 1.2])


BAD = [
    # (override, key path named, words in the reason)
    ("model.alpha='high'", "model.alpha", "number"),
    ("model.alpha=true", "model.alpha", "number"),
    ("model.alpha=1.5", "model.alpha", "(0, 1]"),
    ("model.alpha=0", "model.alpha", "(0, 1]"),
    ("model.alpha=nan", "model.alpha", "finite"),
    ("model.dt=inf", "model.dt", "finite"),
    ("model.dt=-0.1", "model.dt", "> 0"),
    ("model.beta=2.5", "model.beta", "(1, 2]"),
    ("model.beta=1.7", "model.boundary", "Riesz"),
    ("model.nx=3", "model.nx", "[4,"),
    ("model.nx=60.5", "model.nx", "integer"),
    ("model.history='slow'", "model.history", "one of"),
    ("model.bogus=1", "model.bogus", "unknown key"),
    ("bogus=1", "bogus", "unknown key"),
    ("vehicles.kpp=1", "vehicles.kpp", "unknown key"),
    ("model.boundary.kind='periodic'", "model.boundary.kind", "one of"),
    ("model.boundary.value=1.0", "model.boundary.value", "unknown key"),
    ("model.boundary.flux='x'", "model.boundary.flux", "number"),
    ("sources[0].rate=\"__import__('os')\"", "sources[0].rate", "not allowed"),
    ("sources[0].rate='t.real'", "sources[0].rate", "not allowed"),
    ("sources[0].rate='log(t)'", "sources[0].rate", "cannot evaluate"),
    ("sources[0].rate='1 - t'", "sources[0].rate", ">= 0"),
    ("sources[0].rate={form='cubic'}", "sources[0].rate.form", "one of"),
    ("sources[0].rate={form='constant', value=nan}", "sources[0].rate.value", "finite"),
    ("sources[0].rate={form='constant'}", "sources[0].rate.value", "required"),
    ("sources[0].position_m=[2.0, 0.5]", "sources[0].position_m", "outside"),
    ("sources[0].color='red'", "sources[0].color", "unknown key"),
    ("sources[0].path=[[0.0, 0.1, 0.1]]", "sources[0]", "exactly one"),
    ("sources[5].rate='1'", "sources.5", "no such"),
    ("vehicles.order=3", "vehicles.order", "1 or 2"),
    ("vehicles.count=3", "vehicles.initial_m", "needs 3"),
    (
        "vehicles.initial_m=[[2.0, 2.0], [0.3, 0.3], [0.5, 0.5], [0.6, 0.6]]",
        "vehicles.initial_m[0]",
        "outside",
    ),
    ("vehicles.initial_m=[[0.1, 0.1], [0.3], [0.5, 0.5], [0.6, 0.6]]", "vehicles.initial_m[1]", "2 numbers"),
    ("vehicles.payload=-1", "vehicles.payload", ">= 0"),
    ("sensors.collocated=1", "sensors.collocated", "true or false"),
    ("sensors.mesh=[29]", "sensors.mesh", "[n, m]"),
    ("sensors.mesh=[0, 29]", "sensors.mesh[0]", "[1,"),
    ("sensors.period_s=0", "sensors.period_s", "> 0"),
    ("control.coverage='global'", "control.coverage", "one of"),
    ("control.motion='teleport'", "control.motion", "one of"),
    ("control.motion=1", "control.motion", "string"),
    ("control.radius_rule='loose'", "control.radius_rule", "one of"),
    ("control.motion='path'", "vehicles.paths_m", "required when control.motion"),
    ("vehicles.paths_m=[[[0.1, 0.1]], [[0.2, 0.2]], [[0.3, 0.3]]]", "vehicles.paths_m", "needs 4"),
    (
        "vehicles.paths_m=[[0.1, 0.1], [0.2, 0.2], [0.3, 0.3], [0.4, 0.4]]",
        "vehicles.paths_m[0][0]",
        "2 numbers",
    ),
    ("vehicles.paths_m=[[[0.1, 0.1]], [], [[0.3, 0.3]], [[0.4, 0.4]]]", "vehicles.paths_m[1]", "at least 1"),
    (
        "vehicles.paths_m=[[[0.1, 0.1]], [[0.2, 0.2], [0.5, 'x']], [[0.3, 0.3]], [[0.4, 0.4]]]",
        "vehicles.paths_m[1][1]",
        "number",
    ),
    (
        "vehicles.paths_m=[[[0.1, 0.1]], [[0.2, 0.2], [1.5, 0.5]], [[0.3, 0.3]], [[0.4, 0.4]]]",
        "vehicles.paths_m[1][1]",
        "outside",
    ),
    ("vehicles.paths_m='north'", "vehicles.paths_m", "one per vehicle"),
    ("control.params.k=nan", "control.params.k", "finite"),
    ("control.law='bad law!'", "control.law", "name"),
    ("control.start_s=7.0", "control.start_s", "after run.t_end_s"),
    ("control.goal_period_s=0.001", "control.goal_period_s", "model step"),
    ("run.outputs=['x.png']", "run.outputs[0]", "one of"),
    ("run.t_end_s=0", "run.t_end_s", "> 0"),
    (
        "field.polygon_m=[[0.0, 0.0], [1.0, 1.0], [1.0, 0.0], [0.0, 1.0]]",
        "field.polygon_m",
        "Self-intersection",
    ),
    ("field.polygon_m=[[0.0, 0.0], [1.0, 1.0]]", "field.polygon_m", "at least 3"),
    ("field.polygon_m=[[0.0, 0.0], [1.0, 0.0], [2.0, 0.0]]", "field.polygon_m", "no area"),
    ("field.scale_m=0", "field.scale_m", "> 0"),
    ("field.no_spray_m=[[[5.0, 5.0], [6.0, 5.0], [6.0, 6.0]]]", "field.no_spray_m[0]", "outside"),
    ("field.geojson='x.geojson'", "field", "exactly one"),
    ("field.origin={lat_deg=95.0, lon_deg=0.0}", "field.origin.lat_deg", "latitude"),
    ("field.origin={lat_deg=45.0}", "field.origin.lon_deg", "required"),
    ("field.origin={lat_deg=45.0, lon_deg=-200.0}", "field.origin.lon_deg", "longitude"),
]


RENAMED = [
    ("control", "start_t", "control.start_s (seconds)"),
    ("control", "goal_period", "control.goal_period_s (seconds)"),
    ("control", "initial_radius", "control.initial_radius_m (metres)"),
    ("control", "delta_r", "control.delta_r_m (metres)"),
    ("run", "t_end", "run.t_end_s (seconds)"),
]


@pytest.mark.parametrize("table,old,new", RENAMED, ids=[r[1] for r in RENAMED])
def test_renamed_key_names_the_new_one(table, old, new):
    """An old key, in the file or in an override, is one line naming the key that replaced it
    (before the generic "unknown key" error)."""
    tree = tomllib.loads(EX1.read_text())
    new_name = new.split(" ")[0].split(".")[1]
    tree[table][old] = tree[table].pop(new_name)
    want = f"{table}.{old} was renamed {new}"
    with pytest.raises(ConfigError) as from_file:
        mission_from_dict(tree, base=MISSIONS)
    with pytest.raises(ConfigError) as from_set:
        load_mission(EX1, (f"{table}.{old}=0.5",))
    for info in (from_file, from_set):
        assert str(info.value) == want
        assert info.value.key == f"{table}.{old}"


@pytest.mark.parametrize("override,key,reason", BAD, ids=[b[1] + ":" + b[0][:30] for b in BAD])
def test_malformed_names_key_path(override, key, reason):
    with pytest.raises(ConfigError) as info:
        load_mission(EX1, overrides=(override,))
    err = info.value
    assert err.key == key, str(err)
    assert reason in err.reason, str(err)
    msg = str(err)
    assert "\n" not in msg and msg.startswith(f"{key} = ")


def _geo_mission(tmp_path: Path, doc, origin="{ lat_deg = 45.0, lon_deg = 7.0 }") -> Path:
    (tmp_path / "f.geojson").write_text(doc if isinstance(doc, str) else json.dumps(doc))
    text = EX1.read_text().replace(
        "polygon_m = [[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]]",
        "geojson = 'f.geojson'" + (f"\norigin = {origin}" if origin else ""),
    )
    path = tmp_path / "m.toml"
    path.write_text(text)
    return path


def _square_ll(origin: GeoOrigin, size_m: float, e0=0.0, n0=0.0):
    ring = [(e0, n0), (e0 + size_m, n0), (e0 + size_m, n0 + size_m), (e0, n0 + size_m), (e0, n0)]
    out = []
    for e, n in ring:
        lat, lon, _ = origin.to_geodetic(e, n)
        out.append([lon, lat])
    return out


def test_geojson_good_and_bad(tmp_path):
    o = GeoOrigin(45.0, 7.0)
    good = {"type": "Polygon", "coordinates": [_square_ll(o, 1.0)]}
    m = load_mission(_geo_mission(tmp_path, good))
    assert m.field.polygon.area == pytest.approx(1.0, rel=1e-6)
    bow = [_square_ll(o, 1.0)[i] for i in (0, 2, 1, 3, 0)]
    cases = [
        ("{not json", "not JSON"),
        ({"type": "LineString", "coordinates": [[7.0, 45.0], [7.1, 45.0]]}, "Polygon"),
        ({"type": "Polygon", "coordinates": [bow]}, "Self-intersection"),
        (
            {"type": "Polygon", "coordinates": [[[7.0, 45.0], [7.0, 95.0], [7.1, 45.0], [7.0, 45.0]]]},
            "lon/lat",
        ),
        ({"type": "Polygon", "coordinates": [[["7.0", 45.0], [7.0, 45.1], [7.1, 45.0]]]}, "bad position"),
        (
            {
                "type": "FeatureCollection",
                "features": [
                    {"type": "Feature", "properties": {}, "geometry": good},
                    {"type": "Feature", "properties": {"role": "field"}, "geometry": good},
                ],
            },
            "exactly one",
        ),
        (
            {
                "type": "FeatureCollection",
                "features": [{"type": "Feature", "properties": {"role": "pond"}, "geometry": good}],
            },
            "role",
        ),
    ]
    far = {"type": "Polygon", "coordinates": [_square_ll(o, 1.0, 50.0, 50.0)]}
    cases.append(
        (
            {
                "type": "FeatureCollection",
                "features": [
                    {"type": "Feature", "properties": {"role": "field"}, "geometry": good},
                    {"type": "Feature", "properties": {"role": "no-spray"}, "geometry": far},
                ],
            },
            "outside",
        )
    )
    for doc, reason in cases:
        with pytest.raises(ConfigError) as info:
            load_mission(_geo_mission(tmp_path, doc))
        assert info.value.key == "field.geojson" and reason in info.value.reason, str(info.value)
    with pytest.raises(ConfigError) as info:
        load_mission(_geo_mission(tmp_path, good, origin=None))
    assert info.value.key == "field.origin"
    path = _geo_mission(tmp_path, good)
    (tmp_path / "f.geojson").unlink()
    with pytest.raises(ConfigError) as info:
        load_mission(path)
    assert info.value.key == "field.geojson" and "cannot read" in info.value.reason


def test_sensors_from_csv(tmp_path):
    (tmp_path / "s.csv").write_text("x_m,y_m\n0.1,0.2\n0.5,0.5\n0.9,0.3\n")
    text = EX1.read_text().replace("mesh = [29, 29]", "csv = 's.csv'")
    (tmp_path / "m.toml").write_text(text)
    m = load_mission(tmp_path / "m.toml")
    np.testing.assert_array_equal(m.sensors.positions_m, [[0.1, 0.2], [0.5, 0.5], [0.9, 0.3]])
    (tmp_path / "s.csv").write_text("0.1,0.2\n0.5,abc\n")
    with pytest.raises(ConfigError) as info:
        load_mission(tmp_path / "m.toml")
    assert info.value.key == "sensors.csv" and "row 2" in info.value.reason
    (tmp_path / "s.csv").write_text("0.1,0.2\n1.5,0.5\n")
    with pytest.raises(ConfigError) as info:
        load_mission(tmp_path / "m.toml")
    assert info.value.key == "sensors.csv" and "row 2" in info.value.reason
    assert "outside" in info.value.reason


def test_file_level_errors(tmp_path):
    with pytest.raises(ConfigError) as info:
        load_mission(tmp_path / "missing.toml")
    assert info.value.key == "mission"
    (tmp_path / "bad.toml").write_text("name = \n[field\n")
    with pytest.raises(ConfigError) as info:
        load_mission(tmp_path / "bad.toml")
    assert info.value.key == "mission" and "TOML" in info.value.reason
    with pytest.raises(ConfigError) as info:
        loads_mission("name = 'x'\n")
    assert info.value.key == "field" and "required" in info.value.reason


def test_dataclasses_validate_when_built_directly():
    with pytest.raises(ConfigError) as info:
        ModelSpec(alpha=0.0)
    assert info.value.key == "model.alpha"
    assert isinstance(info.value, ValueError)
    m = load_mission(EX1)
    with pytest.raises(AttributeError):
        m.model.alpha = 0.9  # frozen
    with pytest.raises(ValueError):
        m.sensors.positions_m[0, 0] = 5.0  # read-only array
    with pytest.raises(TypeError):
        m.control.params["k"] = 2.0  # read-only mapping


@pytest.mark.parametrize("bad", ["0", "17", "9.5", "true"])
def test_pump_servo_is_an_output_number_1_to_16(bad):
    assert load_mission(DEMO).vehicles.pump_servo == 9
    assert load_mission(DEMO, ("vehicles.pump_servo=12",)).vehicles.pump_servo == 12
    with pytest.raises(ConfigError) as info:
        load_mission(DEMO, (f"vehicles.pump_servo={bad}",))
    assert info.value.key == "vehicles.pump_servo"


@pytest.mark.parametrize(
    "setting,key",
    [
        ("vehicles.min_separation_m=-1", "vehicles.min_separation_m"),
        ("vehicles.fence_margin_m=-1", "vehicles.fence_margin_m"),
        ("vehicles.link_timeout_s=0", "vehicles.link_timeout_s"),
        ("vehicles.link_timeout_s=3", "vehicles.link_timeout_s"),  # could not leave the CVT in 2 s
        ("vehicles.refill_s=-5", "vehicles.refill_s"),
        ("control.max_dose=0", "control.max_dose"),
        ("control.estimator='kalman'", "control.estimator"),
    ],
)
def test_safety_and_estimator_keys_are_checked(setting, key):
    with pytest.raises(ConfigError) as info:
        load_mission(EX1, (setting,))
    assert info.value.key == key
    m = load_mission(EX1, ("vehicles.min_separation_m=0.05", "control.max_dose=3.5"))
    assert (m.vehicles.min_separation_m, m.control.max_dose) == (0.05, 3.5)
    assert m.control.estimator == "readings"  # the paper missions keep the paper's density
    # a mission that does not say: the estimator
    assert load_mission(EX1, ("control.estimator=model",)).control.estimator == "model"
    from cropduster.config.team import ControlSpec

    assert ControlSpec().estimator == "model"


@pytest.mark.parametrize(
    ("key", "bad"),
    [
        ("link_loss_action", "'hover'"),
        ("gcs_failsafe_timeout_s", "1.0"),
        ("gcs_failsafe_timeout_s", "200"),
        ("pump_method", "'relay'"),
    ],
)
def test_link_loss_keys_are_checked(key, bad):
    v = load_mission(DEMO).vehicles
    assert (v.link_loss_action, v.gcs_failsafe_timeout_s, v.pump_method) == ("land", 5.0, "servo")
    with pytest.raises(ConfigError) as info:
        load_mission(DEMO, (f"vehicles.{key}={bad}",))
    assert info.value.key == f"vehicles.{key}"
