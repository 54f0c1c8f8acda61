"""Sweeps: grid expansion, local processes and an in-process Dask cluster give the same table."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import distributed
import pytest

from cropduster.cli import main
from cropduster.errors import ConfigError
from cropduster.sweep import expand, parse_param, run_sweep

ROOT = Path(__file__).resolve().parents[1]
EX1 = ROOT / "missions" / "paper-example-1.toml"
FAST = ("model.nx=16", "model.ny=16", "model.dt=0.02", "run.t_end_s=0.8", "sensors.mesh=[7, 7]",
        "sensors.period_s=0.04", 'run.outputs=["summary.json"]')


def test_expand_is_the_cartesian_grid() -> None:
    cases = expand(["model.alpha=0.7,0.8", "vehicles.kp=1,6,9"], base=["run.t_end_s=1"])
    assert len(cases) == 6
    assert cases[0].overrides == ("run.t_end_s=1", "model.alpha=0.7", "vehicles.kp=1")
    assert cases[-1].overrides[-2:] == ("model.alpha=0.8", "vehicles.kp=9")
    assert len({c.folder for c in cases}) == 6
    assert parse_param("a.b = 1, 2 ,3") == ("a.b", ["1", "2", "3"])
    with pytest.raises(ConfigError, match="--param"):
        parse_param("novalue")
    with pytest.raises(ConfigError, match="--param"):
        expand(["a=1", "a=2"])


def _rows(path: Path) -> list[dict]:
    with open(path, newline="") as fh:
        return list(csv.DictReader(fh))


def test_local_processes_sweep(tmp_path: Path) -> None:
    out = tmp_path / "sw"
    code = main(["sweep", str(EX1), "--param", "model.alpha=0.7,1.0", "--out", str(out),
                 "--workers", "2", "--no-control", *[a for s in FAST for a in ("--set", s)]])
    assert code == 0
    rows = _rows(out / "cases.csv")
    assert [r["case"] for r in rows] == ["model.alpha=0.7", "model.alpha=1.0"]
    for r in rows:
        s = json.loads((out / r["folder"] / "summary.json").read_text())
        assert float(r["peak"]) == pytest.approx(s["peak"])
        assert float(r["final"]) == pytest.approx(s["final"])
        assert float(r["killed_total"]) == s["killed_total"] == 0.0  # --no-control
    # each case really ran its own alpha (over this short horizon, before either peaks, the
    # subdiffusive alpha = 0.7 is ahead: I^alpha of the source is larger at small t)
    assert float(rows[0]["final"]) > float(rows[1]["final"])
    assert (out / "overlay.png").stat().st_size > 1000


def test_dask_cluster_matches_serial(tmp_path: Path) -> None:
    params = ["vehicles.kp=2,6"]
    serial = run_sweep(EX1, params, tmp_path / "serial", base=FAST, workers=1)
    with distributed.LocalCluster(n_workers=1, threads_per_worker=1, processes=False,
                                  dashboard_address=None) as cluster:
        dask = run_sweep(EX1, params, tmp_path / "dask", base=FAST,
                         scheduler=cluster.scheduler_address)
    assert [r["case"] for r in dask] == [r["case"] for r in serial]
    for a, b in zip(serial, dask, strict=True):
        assert a["peak"] == b["peak"] and a["final"] == b["final"]
    assert (tmp_path / "dask" / "cases.csv").exists()


@pytest.mark.parametrize("param,key", [("model.alpha=0.7,7", "model.alpha"),
                                       ("control.params.k=0.5,a", "control.params.k"),
                                       ("control.params.k=0.5,-2", "control.params.k")])
def test_bad_case_value_fails_before_any_case_runs(tmp_path: Path, capsys, param, key) -> None:
    code = main(["sweep", str(EX1), "--param", param, "--out", str(tmp_path / "b"),
                 "--workers", "1", *[a for s in FAST for a in ("--set", s)]])
    assert code == 2
    err = capsys.readouterr().err
    assert key in err and err.count("\n") == 1
    assert not (tmp_path / "b").exists()  # not even case 000 ran
