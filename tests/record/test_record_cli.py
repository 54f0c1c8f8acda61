"""`cropduster record RUN_DIR --mission M --out DIR`: one summary line and the files on success;
bad input is one line on stderr and exit 2 (through the CLI's own error handling)."""

from __future__ import annotations

import importlib
import json
from pathlib import Path

import pytest

from cropduster.geo import GeoOrigin
from cropduster.record.synthetic import polyline_flight, write_vehicle_tlog

MISSIONS = Path(__file__).resolve().parents[2] / "missions"
DEMO = MISSIONS / "demo-field.toml"
ORIGIN = GeoOrigin(41.98702, -93.63125, 300.0)  # demo-field.toml's field.origin
cli = importlib.import_module("cropduster.cli.main")  # the package exports main() under that name


def fly(run: Path) -> Path:
    legs = [((20.0, 20.0), 1000), ((180.0, 20.0), 1600), ((180.0, 40.0), 1000), ((20.0, 40.0), 1600)]
    for sysid in (1, 2):
        samples = polyline_flight(legs, (20.0, 10.0), 5.0)
        write_vehicle_tlog(run / f"vehicle-{sysid}.tlog", sysid, ORIGIN, samples)
    return run


def one_line_error(capsys) -> str:
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("cropduster: error: "), err
    return err


def test_record_writes_the_record_and_prints_one_line(tmp_path, capsys):
    run = fly(tmp_path / "run")
    assert cli.main(["record", str(run), "--mission", str(DEMO), "--out", str(tmp_path / "out")]) == 0
    out = capsys.readouterr().out
    assert out.count("\n") == 1 and out.startswith("North 40, soybean block 3: ") and " L on " in out
    rec = json.loads((tmp_path / "out" / "record.json").read_text())
    assert [d["sysid"] for d in rec["drones"]] == [1, 2] and rec["unit"] == "L"
    # the demo's calibration is linear, 0 L/min at 1000 us to 6 at 2000: 1600 us is 3.6 L/min,
    # over two 160 m spray legs at 5 m/s (64 s) per drone: 2 x 3.84 L
    assert rec["total_l"] == pytest.approx(2 * 3.6 * 64 / 60, rel=0.01)
    assert rec["outside_field_l"] == 0.0 and rec["no_spray_l"] == 0.0
    assert rec["product"]["name"] == "Demo insecticide 2.5 EC (tank mix)"
    assert rec["product"]["rate_l_ha"] == 400.0 and rec["tank_l"] == 20.0
    assert len(rec["mission"]["sha256"]) == 64


def test_out_defaults_to_the_run_directory(tmp_path, capsys):
    run = fly(tmp_path / "run")
    assert cli.main(["record", str(run), "--mission", str(DEMO), "--cell-m", "4"]) == 0
    assert json.loads((run / "record.json").read_text())["cell_m"] == 4.0


def test_a_missing_run_directory(tmp_path, capsys):
    assert cli.main(["record", str(tmp_path / "nope"), "--mission", str(DEMO)]) == 2
    err = one_line_error(capsys)
    assert "RUN_DIR" in err and "no such directory" in err


def test_a_run_directory_without_tlogs(tmp_path, capsys):
    (tmp_path / "readings.csv").write_text("t\n")
    assert cli.main(["record", str(tmp_path), "--mission", str(DEMO)]) == 2
    assert "holds no vehicle-<sysid>.tlog" in one_line_error(capsys)


def test_tlogs_without_positions(tmp_path, capsys):
    (tmp_path / "vehicle-1.tlog").write_bytes(b"")
    assert cli.main(["record", str(tmp_path), "--mission", str(DEMO)]) == 2
    assert "no GLOBAL_POSITION_INT" in one_line_error(capsys)


def test_a_mission_that_does_not_load(tmp_path, capsys):
    run = fly(tmp_path / "run")
    assert cli.main(["record", str(run), "--mission", str(tmp_path / "missing.toml")]) == 2
    one_line_error(capsys)
    assert cli.main(["record", str(run), "--mission", str(DEMO), "--set", "model.alpha=7"]) == 2
    assert "model.alpha" in one_line_error(capsys)


def test_a_mission_without_an_origin(tmp_path, capsys):
    run = fly(tmp_path / "run")
    assert cli.main(["record", str(run), "--mission", str(MISSIONS / "paper-example-1.toml")]) == 2
    assert "field.origin" in one_line_error(capsys)


@pytest.mark.parametrize("argv", [["--cell-m", "0"], ["--cell-m", "x"], []])
def test_bad_options(tmp_path, capsys, argv):
    run = fly(tmp_path / "run")
    mission = [] if not argv else ["--mission", str(DEMO)]
    assert cli.main(["record", str(run), *mission, *argv]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("cropduster record: error: "), err
