"""`cropduster plan`: file formats (schema, pymavlink's mavwp, round trips), geometry of the
plan, sorties, bad input, the prediction against `cropduster simulate`, CVT against lawnmower."""

from __future__ import annotations

import json
import math
from pathlib import Path

import jsonschema
import numpy as np
import pytest
import shapely
from shapely.geometry import LineString, Point, Polygon

from cropduster.cli.main import main
from cropduster.config import load_mission
from cropduster.link.codec import mavlink as M
from cropduster.missionfiles import read_mission_file

ROOT = Path(__file__).resolve().parents[2]
DEMO = ROOT / "missions" / "demo-field.toml"
DATA = Path(__file__).resolve().parents[1] / "data"


@pytest.fixture(scope="module")
def cvt(demo_plan) -> Path:
    return demo_plan  # conftest: the demo field's CVT plan, every format


@pytest.fixture(scope="module")
def lawnmower(tmp_path_factory, cvt) -> Path:
    """The lawnmower at the CVT plan's pesticide (team total). The lawnmower flies its lanes open
    loop, so the demo's control.estimator = "model" changes nothing in its files (checked: every
    file byte-identical with "readings") but costs ~30 s over the plan's closed-loop tries."""
    total = json.loads((cvt / "plan-summary.json").read_text())["pesticide_total"]
    out = tmp_path_factory.mktemp("lawnmower")
    assert (
        main(
            [
                "plan",
                str(DEMO),
                "--out",
                str(out),
                "--pattern",
                "lawnmower",
                "--total",
                repr(total),
                "--set",
                "control.estimator='readings'",
            ]
        )
        == 0
    )
    return out


def _summary(out: Path) -> dict:
    return json.loads((out / "plan-summary.json").read_text())


def _plans(out: Path) -> list[Path]:
    return sorted(out.glob("drone-*.plan"))


def _plan_files(drone: dict) -> list[str]:
    """A plan-summary drone's .plan files, one per sortie in order."""
    return [f for f in drone["files"] if f.endswith(".plan")]


def test_plan_validates_against_qgc_schema(cvt: Path) -> None:
    schema = json.loads((DATA / "qgc-plan.schema.json").read_text())
    jsonschema.Draft202012Validator.check_schema(schema)
    plans = _plans(cvt)
    drones = _summary(cvt)["drones"]
    assert len(plans) == sum(d["sorties"] for d in drones) >= 4
    # a sortie followed by a refill lands at the drone's station, the last returns home
    ends = {f: e for d in drones for f, e in zip(_plan_files(d), d["sortie_end"], strict=True)}
    for p in plans:
        doc = json.loads(p.read_text())
        jsonschema.validate(doc, schema)
        assert doc["mission"]["firmwareType"] == M.MAV_AUTOPILOT_ARDUPILOTMEGA
        items = doc["mission"]["items"]
        assert [it["doJumpId"] for it in items] == list(range(1, len(items) + 1))
        nav = [it for it in items if it["frame"] == 3]
        assert nav and all(it["AltitudeMode"] == 1 for it in nav)
        assert all(it["params"][3] is None for it in nav)  # yaw unset: null (NaN), never 0
        assert items[0]["command"] == M.MAV_CMD_DO_SET_SERVO and items[0]["params"][1] == 1000
        assert items[1]["command"] == M.MAV_CMD_NAV_TAKEOFF
        end = M.MAV_CMD_NAV_LAND if ends[p.name] == "station" else M.MAV_CMD_NAV_RETURN_TO_LAUNCH
        assert items[-1]["command"] == end
        fence = doc["geoFence"]["polygons"]
        # the field, the farmstead's no-spray zone, the pond's buffer
        assert [f["inclusion"] for f in fence] == [True, False, False]
        assert len(doc["rallyPoints"]["points"]) == 1
    # a file missing a section is not a .plan QGC accepts: the schema says so too
    doc = json.loads(plans[0].read_text())
    del doc["rallyPoints"]
    with pytest.raises(jsonschema.ValidationError):
        jsonschema.validate(doc, schema)


def test_px4_firmware_type(tmp_path: Path) -> None:
    out = tmp_path / "px4"
    assert (
        main(
            [
                "plan",
                str(DEMO),
                "--out",
                str(out),
                "--format",
                "plan",
                "--set",
                "plan.autopilot='px4'",
                "--set",
                "run.t_end_s=120",
            ]
        )
        == 0
    )
    doc = json.loads(next(out.glob("*.plan")).read_text())
    assert doc["mission"]["firmwareType"] == M.MAV_AUTOPILOT_PX4
    assert not list(out.glob("*.waypoints")) and not list(out.glob("*.kml"))


def test_wpl_loads_in_mavwp_and_round_trips(cvt: Path) -> None:
    # imported after cropduster.link.codec chose MAVLink 2 (docs/autopilot-notes.md#mavlink-2-and-the-dialect)
    from pymavlink import mavwp

    for p in _plans(cvt):
        wp = p.with_suffix(".waypoints")
        lines = wp.read_text().splitlines()
        assert lines[0] == "QGC WPL 110"
        assert all(len(r.split("\t")) == 12 for r in lines[1:])
        plan, text = read_mission_file(p), read_mission_file(wp)
        loader = mavwp.MAVWPLoader()
        assert loader.load(str(wp)) == len(plan.items) + 1  # row 0 is home
        assert loader.wp(0).x == pytest.approx(plan.home[0], abs=1e-7)
        for k, it in enumerate(plan.items, start=1):
            w = loader.wp(k)
            assert (w.command, w.frame) == (it.command, it.frame)
            assert abs(w.x - it.lat_deg) <= 1e-7 and abs(w.y - it.lon_deg) <= 1e-7
        assert len(text.items) == len(plan.items)
        assert all(a.same(b, deg_tol=1e-7) for a, b in zip(plan.items, text.items, strict=True))
        assert text.home == pytest.approx(plan.home, abs=1e-7)


def test_write_read_write_is_stable(cvt: Path, tmp_path: Path) -> None:
    from cropduster.missionfiles.qgc_plan import write_plan
    from cropduster.missionfiles.wpl import write_wpl

    p = _plans(cvt)[0]
    a = read_mission_file(p)
    b = read_mission_file(write_plan(a, tmp_path / "again.plan"))
    c = read_mission_file(write_wpl(b, tmp_path / "again.waypoints"))
    assert len(a.items) == len(b.items) == len(c.items)
    for x, y, z in zip(a.items, b.items, c.items, strict=True):
        assert x.same(y, deg_tol=1e-7) and x.same(z, deg_tol=1e-7)
        assert math.isnan(x.params[3]) == math.isnan(z.params[3])
    assert b.fence == a.fence and b.rally == a.rally


def test_reads_qgc_and_mission_planner_files(tmp_path: Path) -> None:
    m = read_mission_file(DATA / "qgc-own.plan")
    assert [it.command for it in m.items] == [22, 16, 183, 20]
    assert math.isnan(m.items[0].params[3]) and m.items[1].lat_deg == 47.39871234
    assert m.fence[0].inclusion and len(m.fence[0].vertices) == 4
    assert m.rally == [(47.3983, 8.5452, 30.0)] and m.home == (47.3982, 8.545, 488.1)
    m.check_inside_fence()
    mp = tmp_path / "mp.waypoints"  # as Mission Planner writes it (6 decimals, a comment line)
    mp.write_text(
        "QGC WPL 110\n"
        "0\t1\t0\t16\t0.000000\t0.000000\t0.000000\t0.000000\t47.398200\t8.545000\t488.100000\t1\n"
        "# a comment\n"
        "1\t0\t3\t22\t0.000000\t0.000000\t0.000000\t0.000000\t0.000000\t0.000000\t20.000000\t1\n"
        "2\t0\t3\t16\t0.000000\t0.000000\t0.000000\t0.000000\t47.398712\t8.546123\t20.000000\t1\n"
    )
    w = read_mission_file(mp)
    assert w.home == (47.3982, 8.545, 488.1) and [it.command for it in w.items] == [22, 16]


@pytest.mark.parametrize(
    "text, fragment",
    [
        ('{"fileType": "Plan", "version": 1, "mission": {}, "geoFence": {}}', "rallyPoints"),
        (
            '{"fileType": "Plan", "mission": {"firmwareType": 3, "plannedHomePosition": [1, 2, 3], '
            '"items": [{"type": "ComplexItem"}]}, "geoFence": {}, "rallyPoints": {}}',
            "mission.items[0].type = 'ComplexItem'",
        ),
        (
            '{"fileType": "Plan", "mission": {"firmwareType": 3, "plannedHomePosition": [1, 2, 3], '
            '"items": [{"type": "SimpleItem", "command": 16, "frame": 3, '
            '"params": [0, 0, 0, 0, 95, 8, 10]}]}, '
            '"geoFence": {}, "rallyPoints": {}}',
            "not a latitude/longitude",
        ),
        ("QGC WPL 110\n0\t1\t0\t16\t0\t0\t0\n", "needs 12"),
        (
            "QGC WPL 110\n0\t1\t0\t99999999999999999999\t0\t0\t0\t0\t47.1\t8.5\t10\t1\n",
            "line 2 command = 99999999999999999999: must be in 0..65535",
        ),
        ("QGC WPL 110\n0\t1\t0\t16\t0\t0\t0\t0\t47.1\t8.5\tinf\t1\n", "must be finite or NaN"),
        (
            '{"fileType": "Plan", "mission": {"firmwareType": 3, "plannedHomePosition": [1, 2, 3], '
            '"items": [{"type": "SimpleItem", "command": 16, "frame": 300, '
            '"params": [0, 0, 0, 0, 45, 8, 10]}]}, '
            '"geoFence": {}, "rallyPoints": {}}',
            "mission.items[0] frame = 300: must be in 0..255",
        ),
        ("QGC WPL 110\n" + "[" * 100000 + "\n", "needs 12"),
        ("not a mission", "neither"),
    ],
)
def test_malformed_files_exit_2_naming_file_item_value(tmp_path: Path, capsys, text, fragment) -> None:
    bad = tmp_path / "bad.plan"
    bad.write_text(text)
    assert main(["upload", str(bad), "--vehicle", "tcp:127.0.0.1:9"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and str(bad) in err and fragment in err, err
    assert len(err) < len(str(bad)) + 300, err  # a hostile line is not echoed whole


def test_item_outside_the_fence_and_unreachable_vehicle_exit_2(cvt: Path, tmp_path: Path, capsys) -> None:
    doc = json.loads(_plans(cvt)[0].read_text())
    wp = next(i for i, it in enumerate(doc["mission"]["items"]) if it["command"] == 16)
    doc["mission"]["items"][wp]["params"][4] += 0.01  # ~1.1 km north of the field
    bad = tmp_path / "outside.plan"
    bad.write_text(json.dumps(doc))
    assert main(["upload", str(bad), "--vehicle", "tcp:127.0.0.1:9"]) == 2
    err = capsys.readouterr().err.strip()
    assert f"item {wp + 1} (NAV_WAYPOINT)" in err and "outside the geofence" in err, err
    assert main(["upload", str(_plans(cvt)[0]), "--vehicle", "tcp:127.0.0.1:9", "--timeout", "1"]) == 2
    err = capsys.readouterr().err.strip().splitlines()[-1]
    assert "tcp:127.0.0.1:9" in err and "unreachable" in err, err


def _local(mission, lat: float, lon: float) -> tuple[float, float]:
    e, n, _ = mission.field.origin.to_enu(lat, lon, mission.field.origin.alt_m)
    return e, n


def test_geometry_fence_no_spray_and_field(cvt: Path, lawnmower: Path) -> None:
    """From the written files alone: waypoints in the fence; spray-on legs inside the field and
    farther than the footprint radius from every no-spray zone."""
    mission = load_mission(DEMO)
    radius = mission.vehicles.footprint_radius_m
    zones = shapely.union_all(list(mission.field.no_spray))
    field = mission.field.polygon.buffer(1e-3)
    for out in (cvt, lawnmower):
        spray_legs = 0
        for p in _plans(out):
            m = read_mission_file(p)
            inc = [Polygon([_local(mission, *v) for v in f.vertices]) for f in m.fence if f.inclusion]
            exc = [Polygon([_local(mission, *v) for v in f.vertices]) for f in m.fence if not f.inclusion]
            here = _local(mission, *m.home[:2])
            spraying = False
            for it in m.items:
                if it.command == M.MAV_CMD_DO_SET_SERVO:
                    assert it.params[0] == 9
                    spraying = it.params[1] > 1000
                elif it.command == M.MAV_CMD_NAV_WAYPOINT:
                    nxt = _local(mission, it.lat_deg, it.lon_deg)
                    pt = Point(nxt)
                    assert inc[0].covers(pt) and not any(z.contains(pt) for z in exc), (p, nxt)
                    if spraying:
                        leg = LineString([here, nxt]) if here != nxt else Point(here)
                        assert field.covers(leg), (p, here, nxt)
                        assert zones.distance(leg) > radius, (p, here, nxt)
                        spray_legs += 1
                    here = nxt
                elif it.command == M.MAV_CMD_NAV_RETURN_TO_LAUNCH:
                    assert not spraying  # the pump is off before RTL
        assert spray_legs > 20


def test_simplification_keeps_every_spray_change(cvt: Path) -> None:
    """Every change of PWM in the mission sits at a waypoint, and the GeoJSON spray segments
    are exactly the spray-on legs; the plan has far fewer waypoints than simulated steps."""
    s = _summary(cvt)
    assert s["tolerance_m"] == 0.5
    for d in s["drones"]:
        kinds = []
        for name in _plan_files(d):  # every sortie of the drone
            sortie = [it.command for it in read_mission_file(cvt / name).items]
            for k, c in enumerate(sortie):
                if c == M.MAV_CMD_DO_SET_SERVO and k > 0:
                    before = [x for x in sortie[:k] if x in (M.MAV_CMD_NAV_WAYPOINT, M.MAV_CMD_NAV_TAKEOFF)]
                    assert before  # a spray change comes after reaching a vertex
            kinds += sortie
        gj = json.loads((cvt / f"drone-{d['drone']}.geojson").read_text())
        roles = {f["properties"]["role"] for f in gj["features"]}
        assert roles == {"field", "no-spray", "cell", "path", "spray"}
        n_spray_changes = sum(1 for c in kinds if c == M.MAV_CMD_DO_SET_SERVO)
        n_segments = sum(1 for f in gj["features"] if f["properties"]["role"] == "spray")
        assert n_segments <= n_spray_changes
        assert kinds.count(M.MAV_CMD_NAV_WAYPOINT) < 3001 / 10
        assert (cvt / f"drone-{d['drone']}.kml").read_text().count("<Placemark") >= n_segments


def _keeping_the_plan(monkeypatch) -> list:
    """Make `cropduster plan` keep the Plan it writes (the list it returns gets it): a test that
    checks the plan object as well as the files reads the very plan the files came from instead
    of simulating the same closed loop a second time."""
    from cropduster.missionfiles import planning

    kept, real = [], planning.plan_mission

    def keeping(*args, **kw):
        kept.append(real(*args, **kw))
        return kept[-1]

    monkeypatch.setattr(planning, "plan_mission", keeping)
    return kept


def test_summary_and_sorties(tmp_path: Path, cvt: Path, monkeypatch) -> None:
    s = _summary(cvt)
    mission = load_mission(DEMO)
    # a sortie per fill, each but the last landing at the drone's station (the demo plan is one
    # tank per drone: conftest.demo_plan)
    assert len(s["drones"]) == 4 and all(d["sorties"] == 1 for d in s["drones"])
    for d in s["drones"]:
        assert d["sortie_end"] == ["station"] * (d["sorties"] - 1) + ["rtl"], d["sortie_end"]
        assert 0 < d["pesticide"] <= mission.vehicles.payload * d["sorties"] + 1e-9
        assert d["distance_m"] > 0 and d["flight_time_s"] > 0
    assert s["pesticide_total"] == pytest.approx(sum(d["pesticide"] for d in s["drones"]))
    # a 3-unit tank: each drone's pesticide is carried in ceil(pesticide / 3) sorties, each
    # sortie a complete mission (takeoff ... RTL) releasing no more than the tank
    out = tmp_path / "sorties"
    kept = _keeping_the_plan(monkeypatch)
    same = ("--set", "vehicles.refill_below=0")  # the closed loop of conftest.demo_plan
    assert (
        main(["plan", str(DEMO), "--out", str(out), "--format", "plan", "--set", "plan.tank=3.0", *same]) == 0
    )
    t = _summary(out)
    # each sortie plans at most 97 % of its tank (the waypoint model's error budget), so the
    # same flight in 3-unit sorties releases up to 3 % less than in one 8-unit tank (it did
    # release the same before the sorties were timed by AUTO's model; measured -5.0 %: the
    # levels cut at the end of each sortie, plus the later sorties' transits)
    assert 0.94 * s["pesticide_total"] <= t["pesticide_total"] <= s["pesticide_total"] + 1e-9
    cap, dt = mission.vehicles.spray_max_rate, mission.model.dt * mission.field.time_scale_s
    for d in t["drones"]:
        assert d["pesticide"] <= 0.97 * 3.0 * d["sorties"] + 1e-9
        # the fewest 3-unit sorties that carry it, and one more at most per station refill
        # (each fill is split on its own)
        fewest = math.ceil(d["pesticide"] / 3.0 - 1e-9)
        assert fewest <= d["sorties"] <= fewest + d["sortie_end"].count("station")
        assert len(d["files"]) == d["sorties"]
        for name, end in zip(d["files"], d["sortie_end"], strict=True):
            m = read_mission_file(out / name)
            assert m.items[1].command == M.MAV_CMD_NAV_TAKEOFF
            last = M.MAV_CMD_NAV_LAND if end == "station" else M.MAV_CMD_NAV_RETURN_TO_LAUNCH
            assert m.items[-1].command == last
            assert "sortie" in name
    # the pesticide the files themselves command (PWM x time between waypoints, by the plan's
    # own schedule) is what the summary says: re-derived from the plan object they came from
    (plan,) = kept
    assert plan.mission.plan.tank == 3.0
    for fl in plan.flights:
        for srt in fl.sorties:
            used = np.sum(srt.level / plan.levels * cap * np.diff(srt.t_s) / dt * mission.model.dt)
            assert used <= 0.97 * 3.0 + 1e-6


def test_prediction_agrees_with_simulate(cvt: Path, tmp_path: Path) -> None:
    """The plan's prediction replays the simplified, PWM-quantised flights as AUTO flies them
    (ArduCopter's measured waypoint model: later than the closed loop on the short legs);
    `cropduster simulate` runs the closed loop they came from. Spraying later can only leave
    more pest: measured final amount 3.23 vs 2.65 (+22 %), reduction 74.2 % vs 78.8 %, and the
    planned pesticide 30.57 vs 31.30 sprayed (-2.3 %: three of the four sorties held to 97 %
    of the tank)."""
    s = _summary(cvt)
    out = tmp_path / "sim"
    assert (
        main(
            [
                "simulate",
                str(DEMO),
                "--out",
                str(out),
                "--no-baseline",  # no figures: the
                "--set",
                'run.outputs=["summary.json"]',
                "--set",
                "vehicles.refill_below=0",  # the closed loop of conftest.demo_plan
            ]
        )
        == 0
    )  # numbers are all it reads
    sim = json.loads((out / "summary.json").read_text())
    pred = s["predicted"]
    assert sim["amount_final"] < pred["amount_final"] < 1.3 * sim["amount_final"]
    sim_reduction = 1 - sim["amount_final"] / pred["uncontrolled_amount_final"]
    assert 0 < sim_reduction - pred["reduction"] < 0.06
    assert s["closed_loop"]["amount_final"] == pytest.approx(sim["amount_final"], rel=1e-9)
    assert 0.97 * sim["sprayed_total"] <= s["pesticide_total"] <= sim["sprayed_total"]


def test_cvt_kills_more_per_pesticide_than_lawnmower(cvt: Path, lawnmower: Path) -> None:
    """Same pesticide (within 3 %): the CVT plan kills more pest per unit and ends lower.
    Measured on the demo field: 0.480 vs 0.266 killed per unit, final 2.77 vs 6.38. (The lawnmower
    meets a requested total only to its PWM/lane quantisation and the spray gate: asked for the
    CVT's 31.19, it sprays 31.21.)"""
    c, lm = _summary(cvt), _summary(lawnmower)
    assert lm["pesticide_total"] == pytest.approx(c["pesticide_total"], rel=0.03)
    assert c["predicted"]["killed_per_pesticide"] > 1.3 * lm["predicted"]["killed_per_pesticide"]
    assert c["predicted"]["amount_final"] < lm["predicted"]["amount_final"]
    assert lm["predicted"]["reduction"] > 0.2  # the baseline does work, just less
    assert any(d["sorties"] > 1 for d in lm["drones"])  # lanes need more than one tank


def test_sprayer_on_off_where_the_mission_says(tmp_path: Path) -> None:
    """[plan] spray = "sprayer": DO_SPRAYER 1/0 at the spray changes, no DO_SET_SERVO, and the
    pump is off (DO_SPRAYER 0) before RTL."""
    out = tmp_path / "sprayer"
    assert (
        main(
            [
                "plan",
                str(DEMO),
                "--out",
                str(out),
                "--format",
                "wpl",
                "--set",
                "plan.spray='sprayer'",
                "--set",
                "run.t_end_s=150",
            ]
        )
        == 0
    )
    files = sorted(out.glob("*.waypoints"))
    assert files
    for f in files:
        items = read_mission_file(f).items
        cmds = [it.command for it in items]
        assert M.MAV_CMD_DO_SET_SERVO not in cmds
        sprayer = [it.params[0] for it in items if it.command == M.MAV_CMD_DO_SPRAYER]
        assert 1.0 in sprayer and sprayer[-1] == 0.0
        assert all(a != b for a, b in zip(sprayer[1:], sprayer[2:], strict=False))  # on/off only
        assert cmds[-1] == M.MAV_CMD_NAV_RETURN_TO_LAUNCH


def _survey(path: Path, until_s: float) -> Path:
    """Ground-sensor readings of the demo field's truth every sensors.period_s up to until_s."""
    import csv

    from cropduster.simulation.world import TruthWorld

    mission = load_mission(DEMO)
    world = TruthWorld(mission)
    every = round(mission.sensors.period_s / world.dt_s)
    steps = round(until_s / world.dt_s)
    with open(path, "w", newline="") as fh:
        out = csv.writer(fh)
        out.writerow(["sensor", "t", "x_m", "y_m", "value"])
        for k in range(steps + 1):
            if k % every == 0:
                out.writerows((r.sensor, r.t, r.x_m, r.y_m, r.value) for r in world.sample())
            if k < steps:
                world.step()
    return path


def test_plan_from_readings(tmp_path: Path, capsys, monkeypatch) -> None:
    """A 40 s survey (the demo's control.start_s) assimilated by the estimator: its sources sit
    at the scouted hotspot (150, 40) m, and the plan made from them, replayed on the TRUE field,
    brings the pest down almost as far as the plan from the known sources (more than 60 %; the
    known sources' plan: 74.2 %). Its own forecast is not the truth's (constant sources, see
    forecast.py)."""
    from cropduster.missionfiles.planning import predict

    survey = _survey(tmp_path / "survey.csv", 40.0)
    out = tmp_path / "surveyed"
    kept = _keeping_the_plan(monkeypatch)
    assert (
        main(["plan", str(DEMO), "--out", str(out), "--format", "plan", "--from-readings", str(survey)]) == 0
    )
    fc = _summary(out)["forecast"]
    assert fc["readings"] > 1000 and fc["survey_end_s"] == pytest.approx(40.0)
    pos = np.array([s["position_m"] for s in fc["sources"]])
    rate = np.array([s["rate"] for s in fc["sources"]])
    centre = (pos * rate[:, None]).sum(axis=0) / rate.sum()
    assert np.hypot(*(centre - [150.0, 40.0])) < 15.0, centre
    from cropduster.missionfiles.forecast import read_readings, surveyed_mission

    truth = load_mission(DEMO)
    derived, _ = surveyed_mission(truth, read_readings(survey))
    (plan,) = kept  # the plan the files came from, made on the derived mission
    assert [(x.rate_text, x.path_model.tolist()) for x in plan.mission.sources] == [
        (x.rate_text, x.path_model.tolist()) for x in derived.sources
    ]
    plan.mission = truth  # the same flights, on the real infestation
    assert predict(plan)["reduction"] > 0.6
    bad = tmp_path / "bad.csv"
    bad.write_text("sensor,t,x_m,y_m,value\n1,0.0,10.0,10.0,nan\n")
    assert main(["plan", str(DEMO), "--out", str(tmp_path / "x"), "--from-readings", str(bad)]) == 2
    err = capsys.readouterr().err.strip()
    assert str(bad) in err and "line 2" in err and "nan" in err, err
