"""A job in litres: [product], [operator] and the sprayer keys turn into the model's figures
(payload, spray cap, the label as a dose), fields come from farm GIS files (KML, KMZ, GeoJSON,
shapefile; exclusions, buffered water, concave fields and holes), and every kind of bad input is
one line naming the key (the file and feature for GIS files) with exit 2."""

from __future__ import annotations

import json
import zipfile
from pathlib import Path

import numpy as np
import pytest
import shapefile
from shapely.geometry import Polygon, box

from cropduster.cli.main import main
from cropduster.config import load_mission
from cropduster.config.product import label_dose_model
from cropduster.config.tomlwrite import dumps_toml
from cropduster.geo import GeoOrigin
from cropduster.safety import Geofence, SprayGate
from tests.job_helpers import DEMO, MISSIONS, demo_tree, model_units_demo

ORIGIN = GeoOrigin(41.98702, -93.63125, 300.0)


def lonlat(points_m):
    """Local metres -> (lon, lat) around the demo's origin."""
    out = []
    for x, y in points_m:
        lat, lon, _ = ORIGIN.to_geodetic(x, y, 0.0)
        out.append((lon, lat))
    return out


def kml(placemarks: dict[str, list[list[tuple[float, float]]]]) -> str:
    """A KML document: one Placemark per name, each a Polygon of rings (metres; outer, holes)."""

    def ring(r):
        return " ".join(f"{lon:.9f},{lat:.9f},0" for lon, lat in lonlat(r))

    body = ""
    for name, rings in placemarks.items():
        inner = "".join(
            f"<innerBoundaryIs><LinearRing><coordinates>{ring(h)}</coordinates></LinearRing></innerBoundaryIs>"
            for h in rings[1:]
        )
        body += (
            f"<Placemark><name>{name}</name><Polygon><outerBoundaryIs><LinearRing><coordinates>"
            f"{ring(rings[0])}</coordinates></LinearRing></outerBoundaryIs>{inner}</Polygon></Placemark>"
        )
    return (
        f'<?xml version="1.0"?><kml xmlns="http://www.opengis.net/kml/2.2"><Document>{body}</Document></kml>'
    )


# an L-shaped (concave) field with a hole, a shed to exclude and a pond south of it
L_FIELD = [(0, 0), (200, 0), (200, 60), (80, 60), (80, 150), (0, 150), (0, 0)]
HOLE = [(120, 20), (150, 20), (150, 40), (120, 40), (120, 20)]
SHED = [(10, 100), (30, 100), (30, 120), (10, 120), (10, 100)]
POND = [(150, -25), (170, -25), (170, -5), (150, -5), (150, -25)]  # 5 m south of the field


def job_mission(tmp_path: Path, field: dict, **product) -> Path:
    """The demo mission with another [field] (and [product] keys changed), written to tmp_path."""
    tree = demo_tree()
    tree["field"] = {k: tree["field"][k] for k in ("origin", "scale_m", "time_scale_s")} | field
    tree["product"].update(product)
    tree["vehicles"]["initial_m"] = [[20.0, 10.0], [45.0, 10.0], [60.0, 10.0], [70.0, 10.0]]
    p = tmp_path / "job.toml"
    p.write_text(dumps_toml(tree))
    return p


def write_farm(tmp_path: Path) -> Path:
    p = tmp_path / "farm.kml"
    p.write_text(kml({"block 7": [L_FIELD, HOLE], "shed": [SHED], "pond": [POND]}))
    return p


def test_the_bundled_job_flies_the_model_units_it_stands_for():
    """20 L x 0.4 = payload 8; 6 L/min = 0.1 L/s x 100 s x 0.4 = spray cap 4; the label's
    400 L/ha x 0.4 / 10^4 m^2 x (200 m)^2 = dose 640 per model area."""
    job, model = load_mission(DEMO), model_units_demo()
    assert job.vehicles.payload == pytest.approx(model.vehicles.payload) == 8.0
    assert job.vehicles.spray_max_rate == pytest.approx(model.vehicles.spray_max_rate) == 4.0
    assert label_dose_model(job.product, job.field.scale_m) == pytest.approx(640.0)
    assert model.product is None and label_dose_model(model.product, 200.0) is None
    assert job.field.polygon.equals_exact(model.field.polygon, 1e-6)
    assert job.field.no_spray[0].equals_exact(model.field.no_spray[0], 1e-6)
    sp = job.sprayer
    assert sp.flow_l_min(4.0, job.product, job.field.time_scale_s) == pytest.approx(6.0)
    assert sp.pwm_for_rate(2.0, job.product, job.field.time_scale_s) == pytest.approx(1500.0)


def test_the_rate_to_pwm_round_trip_is_within_one_microsecond():
    job = load_mission(DEMO)
    cal, ts = job.sprayer.flow_calibration, job.field.time_scale_s
    for pwm in np.linspace(1001.0, 1999.0, 37):
        rate = float(cal.flow_l_min(pwm)) / 60.0 * ts * job.product.kill_per_l
        assert abs(job.sprayer.pwm_for_rate(rate, job.product, ts) - pwm) < 1.0


def test_a_job_without_a_product_flies_as_in_model_units():
    """The bundled job and its model-unit twin (no [product], the GeoJSON field) fly the same
    closed loop to the last bit: the pond's buffer lies where no drone sprays, the label never
    binds (summary interventions)."""
    from cropduster.simulation.closed_loop import SimOptions, simulate

    opts = SimOptions(frames=0, snapshot_times=())
    a = simulate(load_mission(DEMO, ("run.t_end_s=120",)), opts)
    b = simulate(model_units_demo(("run.t_end_s=120",)), opts)
    assert np.array_equal(a.total, b.total) and np.array_equal(a.sprayed, b.sprayed)
    assert "label_rate" not in a.interventions and a.interventions == b.interventions


def test_the_label_caps_a_law_that_asks_for_more():
    """A label of 30 L/ha (dose 48) against a law that sprays the hotspot at the pump's cap: the
    guard cuts the rates (label_rate interventions) and no grid node's dose passes the label."""
    from cropduster.control import Controller
    from cropduster.simulation.closed_loop import SimOptions, StepEvent, evolve

    m = load_mission(DEMO, ("run.t_end_s=200", "product.rate_l_ha=30", "control.params.k=5"))
    limit = label_dose_model(m.product, m.field.scale_m)
    assert limit == pytest.approx(48.0)
    captured: list[Controller] = []
    original = Controller.__init__

    def keep(self, *a, **kw):
        original(self, *a, **kw)
        captured.append(self)

    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(Controller, "__init__", keep)
        events = list(evolve(m, SimOptions(frames=0, snapshot_times=())))
    capped = [iv for ev in events for iv in getattr(ev, "interventions", ()) if iv.rule == "label_rate"]
    assert len(capped) > 10 and "label 30 L/ha" in capped[0].detail
    assert all(type(iv.vehicle) is int for iv in capped)  # decisions.jsonl writes them as JSON
    dose = captured[0].safety.dose
    assert dose.cap and dose.max_dose == pytest.approx(limit)
    assert 0.99 * limit <= dose.dose.max() <= limit * (1 + 1e-9)
    # the flight as the record maps it (the disc under each drone, through the calibration)
    applied = as_applied_of(m, [ev for ev in events if isinstance(ev, StepEvent)])
    assert 25.0 < applied.max_l_ha <= 30.0, applied.max_l_ha  # the guard counts the map's rounding


def as_applied_of(m, steps):
    """The as-applied map of a simulated flight: each drone's spray positions and rates (the
    PWM the calibration gives for its flow) as drone logs, through the record's map."""
    from cropduster.record.as_applied import build_as_applied
    from cropduster.record.flightlog import DroneLog
    from cropduster.record.job import job_from_mission

    dt_s = m.model.dt * m.field.time_scale_s
    t = np.array([ev.t for ev in steps]) - dt_s
    logs = []
    for i in range(m.vehicles.count):
        pos = np.array([ev.spray_positions_m[i] for ev in steps])
        pwm = [m.sprayer.pwm_for_rate(float(ev.rates[i]), m.product, m.field.time_scale_s) for ev in steps]
        logs.append(DroneLog.from_local(i + 1, m.field.origin, t, pos, np.array(pwm)))
    return build_as_applied(logs, job_from_mission(m))


def test_a_farm_kml_gives_a_concave_field_with_its_hole_exclusion_and_buffered_water(tmp_path):
    write_farm(tmp_path)
    field = {"file": "farm.kml", "name": "block 7", "exclusions_from": ["shed"], "water_from": "pond"}
    m = load_mission(job_mission(tmp_path, field, water_buffer_m=15.0))
    f = m.field
    assert f.name == "block 7" and f.polygon.area == pytest.approx(200 * 60 + 80 * 90 - 30 * 20, rel=1e-5)
    assert len(f.polygon.interiors) == 1
    hole, shed, water = f.no_spray
    assert hole.area == pytest.approx(600, rel=1e-5) and shed.area == pytest.approx(400, rel=1e-5)
    pond = Polygon(POND)
    # water grown by 15 m, mitred (never short of the buffer: the square pond's square), and it
    # reaches 10 m into the field
    assert (
        water.contains(pond.buffer(15.0 - 1e-3))
        and water.symmetric_difference(box(135, -40, 185, 10)).area < 0.1
    )
    assert water.intersection(f.polygon).bounds[3] == pytest.approx(10.0, abs=0.05)
    gate = SprayGate(Geofence(f.polygon, f.no_spray, 3.0), 2.0)
    pts = np.array([[40.0, 30.0], [135.0, 30.0], [20.0, 110.0], [160.0, 2.0], [150.0, 120.0]])
    why = gate.reasons(pts, np.ones(5), np.ones(5, dtype=bool))
    assert why[0] == "" and all(why[1:])  # the hole, the shed, the water buffer, the concave notch


@pytest.mark.parametrize("kind", ["kmz", "geojson", "shp"])
def test_the_same_farm_in_every_format_gives_the_same_field(tmp_path, kind):
    feats = {"block 7": [L_FIELD, HOLE], "shed": [SHED], "pond": [POND]}
    if kind == "kmz":
        with zipfile.ZipFile(tmp_path / "farm.kmz", "w") as z:
            z.writestr("doc.kml", kml(feats))
    elif kind == "geojson":
        doc = {
            "type": "FeatureCollection",
            "features": [
                {
                    "type": "Feature",
                    "properties": {"name": n},
                    "geometry": {"type": "Polygon", "coordinates": [lonlat(r) for r in rings]},
                }
                for n, rings in feats.items()
            ],
        }
        (tmp_path / "farm.geojson").write_text(json.dumps(doc))
    else:
        with shapefile.Writer(str(tmp_path / "farm"), shapeType=shapefile.POLYGON) as w:
            w.field("NAME", "C", 40)
            for n, rings in feats.items():  # shapefile rings: outer clockwise, holes counter-clockwise
                w.poly([lonlat(rings[0])[::-1], *(lonlat(h) for h in rings[1:])])
                w.record(n)
    field = {"file": f"farm.{kind}", "name": "block 7", "exclusions_from": ["shed"], "water_from": ["pond"]}
    m = load_mission(job_mission(tmp_path, field))
    write_farm(tmp_path)
    ref = load_mission(job_mission(tmp_path, {**field, "file": "farm.kml"}))
    assert m.field.polygon.equals_exact(ref.field.polygon, 1e-3)  # the KML's 9 decimals: 0.1 mm
    assert len(m.field.no_spray) == 3
    for a, b in zip(m.field.no_spray, ref.field.no_spray, strict=True):
        assert a.symmetric_difference(b).area < 1e-4 * b.area  # 0.1 mm along the edges


def test_exclusions_and_water_from_other_files(tmp_path):
    write_farm(tmp_path)
    (tmp_path / "water.kml").write_text(
        kml({"pond": [POND], "far lake": [[(900, 900), (950, 900), (950, 950), (900, 900)]]})
    )
    field = {
        "file": "farm.kml",
        "name": "block 7",
        "exclusions_from": ["farm.kml#shed"],
        "water_from": "water.kml",
    }
    m = load_mission(job_mission(tmp_path, field, water_buffer_m=12.0))
    assert len(m.field.no_spray) == 3  # hole, shed, pond; the far lake's buffer does not reach the field


BOWTIE = [(0, 0), (100, 100), (100, 0), (0, 100), (0, 0)]


@pytest.mark.parametrize(
    ("setup", "field", "product", "start", "words"),
    [
        (
            lambda d: (d / "farm.kml").write_text(kml({"block 7": [BOWTIE]})),
            {"file": "farm.kml"},
            {},
            "field.file = '",
            ["farm.kml", "feature 'block 7'", "self-intersecting"],
        ),
        (
            lambda d: (d / "farm.kml").write_text(
                '<kml xmlns="http://www.opengis.net/kml/2.2"><Placemark><name>block 7</name><Polygon>'
                "<outerBoundaryIs><LinearRing><coordinates> </coordinates></LinearRing></outerBoundaryIs>"
                "</Polygon></Placemark></kml>"
            ),
            {"file": "farm.kml"},
            {},
            "field.file = '",
            ["farm.kml", "feature 'block 7'", "empty geometry"],
        ),
        (
            write_farm,
            {"file": "farm.kml", "name": "block 9"},
            {},
            "field.file = '",
            ["farm.kml", "feature 'block 9'", "no feature of that name", "'block 7'"],
        ),
        (
            write_farm,
            {"file": "farm.kml", "name": "block 7", "exclusions_from": ["barn"]},
            {},
            "field.exclusions_from = '",
            ["farm.kml", "feature 'barn'", "no feature of that name"],
        ),
        (
            lambda d: (d / "farm.kml").write_text('{"type": "FeatureCollection", "features": []}'),
            {"file": "farm.kml"},
            {},
            "field.file = '",
            ["farm.kml", "not a KML file (not XML"],
        ),
        (
            lambda d: (d / "farm.kmz").write_text("<kml/>"),
            {"file": "farm.kmz"},
            {},
            "field.file = '",
            ["farm.kmz", "not a KMZ file (not a zip archive)"],
        ),
        (
            lambda d: (d / "farm.shp").write_bytes(b"not a shapefile at all" * 10),
            {"file": "farm.shp"},
            {},
            "field.file = '",
            ["farm.shp", "not a shapefile"],
        ),
        (
            lambda d: (d / "farm.dxf").write_text("0\nSECTION\n"),
            {"file": "farm.dxf"},
            {},
            "field.file = '",
            ["farm.dxf", "not a KML/KMZ, shapefile (.shp) or GeoJSON file"],
        ),
        (
            lambda d: None,
            {"file": "missing.kml"},
            {},
            "field.file = '",
            ["missing.kml", "cannot read: No such file or directory; looked for in"],
        ),
        (
            write_farm,
            {"file": "farm.kml", "name": "block 7"},
            {"kill_per_l": 0},
            "product.kill_per_l = 0: ",
            ["> 0"],
        ),
        (
            write_farm,
            {"file": "farm.kml", "name": "block 7"},
            {"min_rate_l_ha": 500.0},
            "product.min_rate_l_ha = 500.0: ",
            ["above product.rate_l_ha = 400"],
        ),
        (
            write_farm,
            {"file": "farm.kml", "name": "block 7"},
            {"colour": "red"},
            "product.colour = 'red': ",
            ["unknown key"],
        ),
    ],
)
def test_bad_input_is_one_line_and_exit_2(tmp_path, capsys, setup, field, product, start, words):
    setup(tmp_path)
    mission = job_mission(tmp_path, field, **product)
    assert main(["simulate", str(mission), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith(f"cropduster: error: {start}"), err
    for w in words:
        assert w in err, (w, err)


@pytest.mark.parametrize(
    ("edit", "start", "words"),
    [
        (lambda t: t["product"].pop("kill_per_l"), "product.kill_per_l = None: ", ["is required"]),
        (lambda t: t["vehicles"].pop("tank_l"), "vehicles.tank_l = None: ", ["is required with [product]"]),
        (
            lambda t: t["vehicles"].pop("flow_calibration"),
            "vehicles.flow_calibration = None: ",
            ["is required with [product]"],
        ),
        (
            lambda t: t["vehicles"].update(payload=8.0),
            "vehicles.payload = 8.0: ",
            ["follows from", "remove it"],
        ),
        (
            lambda t: t["vehicles"].update(flow_calibration=[[1000, 0.0], [1500, 3.0], [1400, 4.0]]),
            "vehicles.flow_calibration[2] = [1400, 4]: ",
            ["not monotone"],
        ),
        (lambda t: t["vehicles"].update(tank_l=-1.0), "vehicles.tank_l = -1.0: ", ["> 0"]),
        (lambda t: t["operator"].pop("name"), "operator.name = None: ", ["is required"]),
        (
            lambda t: t["field"].update(geojson="fields/demo-field.geojson"),
            "field = 'polygon_m/geojson/file': ",
            ["exactly one of"],
        ),
    ],
)
def test_bad_job_keys_are_one_line_and_exit_2(tmp_path, capsys, edit, start, words):
    tree = demo_tree()
    edit(tree)
    tree["field"]["file"] = str(MISSIONS / "fields" / "demo-farm.kml")
    if "geojson" in tree["field"]:
        tree["field"]["geojson"] = str(MISSIONS / "fields" / "demo-field.geojson")
    p = tmp_path / "m.toml"
    p.write_text(dumps_toml(tree))
    assert main(["simulate", str(p), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith(f"cropduster: error: {start}"), err
    for w in words:
        assert w in err, (w, err)
