"""Sweeps: grid expansion, local processes, and a real Dask cluster (a `dask scheduler` and two
`dask worker` processes on 127.0.0.1 that never see the mission's files) give the same table."""

from __future__ import annotations

import csv
import json
import shutil
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import distributed
import pytest

from cropduster.cli.main import main
from cropduster.errors import ConfigError
from cropduster.geo import GeoOrigin
from cropduster.simulation.sweep import expand, parse_param, prepare, run_cases, write_outputs

ROOT = Path(__file__).resolve().parents[2]
EX1 = ROOT / "missions" / "paper-example-1.toml"
FAST = (
    "model.nx=16",
    "model.ny=16",
    "model.dt=0.02",
    "run.t_end_s=0.8",
    "sensors.mesh=[7, 7]",
    "sensors.period_s=0.04",
    'run.outputs=["summary.json"]',
)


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
    code = main(
        [
            "sweep",
            str(EX1),
            "--param",
            "model.alpha=0.7,1.0",
            "--out",
            str(out),
            "--workers",
            "2",
            "--no-control",
            *[a for s in FAST for a in ("--set", s)],
        ]
    )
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


def _geo_mission(folder: Path) -> Path:
    """Example I on a unit-square field given as GeoJSON, with its sensors in a CSV: a mission
    with both kinds of side file, in `folder`."""
    folder.mkdir()
    origin = GeoOrigin(45.0, 7.0, 100.0)
    ring = []
    for e, n in ((0, 0), (1, 0), (1, 1), (0, 1), (0, 0)):
        lat, lon, _ = origin.to_geodetic(e, n)
        ring.append([lon, lat])
    (folder / "square.geojson").write_text(json.dumps({"type": "Polygon", "coordinates": [ring]}))
    (folder / "sensors.csv").write_text(
        "x_m,y_m\n" + "".join(f"{i / 6},{j / 6}\n" for i in range(1, 6) for j in range(1, 6))
    )
    text = (
        EX1.read_text()
        .replace(
            "polygon_m = [[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]]",
            'geojson = "square.geojson"\norigin = { lat_deg = 45.0, lon_deg = 7.0, alt_m = 100.0 }',
        )
        .replace("mesh = [29, 29]", 'csv = "sensors.csv"')
    )
    (folder / "geo.toml").write_text(text)
    return folder / "geo.toml"


@pytest.fixture
def dask_cluster(tmp_path: Path) -> Iterator[str]:
    """A `dask scheduler` and two `dask worker` processes on 127.0.0.1 (ephemeral ports), each
    worker in a folder of its own as its working directory; yields the scheduler address. The
    workers start with the scheduler (both read its address from the scheduler file) and import
    cropduster while it comes up (--preload): a fresh process takes seconds to import it."""
    home = tmp_path / "cluster"
    home.mkdir()
    info = home / "scheduler.json"
    procs: list[subprocess.Popen] = []

    def start(args: list[str], cwd: Path) -> None:
        with open(cwd / "log.txt", "w") as log:
            procs.append(
                subprocess.Popen(
                    [sys.executable, "-m", "dask", *args], cwd=cwd, stdout=log, stderr=subprocess.STDOUT
                )
            )

    try:
        start(
            [
                "scheduler",
                "--host",
                "127.0.0.1",
                "--port",
                "0",
                "--no-dashboard",
                "--scheduler-file",
                str(info),
            ],
            home,
        )
        for i in range(2):
            wd = home / f"worker{i}"
            wd.mkdir()
            start(
                [
                    "worker",
                    "--scheduler-file",
                    str(info),
                    "--name",
                    f"w{i}",
                    "--host",
                    "127.0.0.1",
                    "--nthreads",
                    "1",
                    "--no-nanny",
                    "--no-dashboard",
                    "--local-directory",
                    str(wd),
                    "--preload",
                    "cropduster.simulation.sweep",
                ],
                wd,
            )
        deadline = time.monotonic() + 60
        while not info.exists() or not info.read_text().strip():
            assert procs[0].poll() is None, (home / "log.txt").read_text()
            assert time.monotonic() < deadline, "the scheduler did not start"
            time.sleep(0.05)
        address = json.loads(info.read_text())["address"]
        assert address.startswith("tcp://127.0.0.1:")
        with distributed.Client(address, timeout=30) as client:
            client.wait_for_workers(2, timeout=120)
        yield address
        with distributed.Client(address, timeout=30) as client:
            client.shutdown()  # scheduler and workers close (much faster than SIGTERM)
    finally:
        for p in procs:
            try:
                p.wait(15)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()


def test_real_cluster_matches_local_pool_without_the_mission_files(
    tmp_path: Path, capsys, dask_cluster: str
) -> None:
    """The mission (TOML, GeoJSON field, sensor CSV) is in a folder that is deleted once the
    cases are prepared, before any reaches a worker: the workers get it as data only. Their
    cases.csv is the local process pool's, column for column (but wall time); so is that of
    `cropduster sweep --scheduler` on a fresh copy of the mission."""
    fast = (
        "model.nx=16",
        "model.ny=16",
        "model.dt=0.02",
        "run.t_end_s=0.8",
        "sensors.period_s=0.04",
        'run.outputs=["summary.json", "total.png"]',
    )
    mission = _geo_mission(tmp_path / "mission")
    prepared = prepare(mission, ["vehicles.kp=2,6"], base=fast)
    shutil.rmtree(mission.parent)
    t0 = time.monotonic()
    write_outputs(run_cases(prepared, scheduler=dask_cluster), tmp_path / "dask", title="geo")
    cold_s = time.monotonic() - t0
    write_outputs(run_cases(prepared, workers=2), tmp_path / "local", title="geo")
    again = _geo_mission(tmp_path / "again")
    t0 = time.monotonic()
    assert (
        main(
            [
                "sweep",
                str(again),
                "--param",
                "vehicles.kp=2,6",
                "--out",
                str(tmp_path / "cli"),
                "--scheduler",
                dask_cluster,
                *[a for s in fast for a in ("--set", s)],
            ]
        )
        == 0
    )
    warm_s = time.monotonic() - t0
    tables = [_rows(tmp_path / d / "cases.csv") for d in ("dask", "local", "cli")]
    for t in tables:
        for r in t:
            assert float(r.pop("wall_time_s")) > 0
    assert tables[0] == tables[1] == tables[2]
    a = tables[0]
    assert [r["case"] for r in a] == ["vehicles.kp=2", "vehicles.kp=6"]
    assert a[0]["peak"] != a[1]["peak"]  # each case ran its own kp
    assert float(a[0]["sensors_read_total"]) > 0
    for r in a:  # the files a worker wrote came back into the case's folder here
        s = json.loads((tmp_path / "dask" / r["folder"] / "summary.json").read_text())
        assert float(r["final"]) == s["final"]
        assert (tmp_path / "dask" / r["folder"] / "total.png").stat().st_size > 1000
    with capsys.disabled():
        print(f"\n2 cases on the cluster: {cold_s:.1f} s cold, {warm_s:.1f} s warm (CLI)")


@pytest.mark.parametrize(
    "param,key",
    [
        ("model.alpha=0.7,7", "model.alpha"),
        ("control.params.k=0.5,a", "control.params.k"),
        ("control.params.k=0.5,-2", "control.params.k"),
    ],
)
def test_bad_case_value_fails_before_any_case_runs(tmp_path: Path, capsys, param, key) -> None:
    code = main(
        [
            "sweep",
            str(EX1),
            "--param",
            param,
            "--out",
            str(tmp_path / "b"),
            "--workers",
            "1",
            *[a for s in FAST for a in ("--set", s)],
        ]
    )
    assert code == 2
    err = capsys.readouterr().err
    assert key in err and err.count("\n") == 1
    assert not (tmp_path / "b").exists()  # not even case 000 ran


def test_a_scheduler_without_the_cluster_extra_names_the_extra(tmp_path: Path, capsys, monkeypatch) -> None:
    monkeypatch.setitem(sys.modules, "distributed", None)  # `import distributed` fails: not installed
    out = tmp_path / "s"
    sets = [a for s in FAST for a in ("--set", s)]
    argv = ["sweep", str(EX1), "--param", "model.alpha=0.7,0.8", "--out", str(out), *sets]
    code = main([*argv, "--scheduler", "tcp://127.0.0.1:8786"])
    assert code == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1, err
    assert err.startswith("cropduster: error: --scheduler = 'tcp://127.0.0.1:8786': ")
    assert "pip install -e '.[cluster]'" in err
    assert not [p for p in out.iterdir() if p.is_dir()]  # no case ran


def test_a_bundle_rebuilds_the_mission_from_its_file(tmp_path: Path) -> None:
    """The bundled mission (text + side files, opened elsewhere) runs exactly like the mission
    loaded from its folder; an override naming another side file bundles that file."""
    from cropduster.config import load_mission
    from cropduster.simulation.bundle import MissionBundle
    from cropduster.simulation.closed_loop import SimOptions, simulate

    fast = (
        "model.nx=16",
        "model.ny=16",
        "model.dt=0.02",
        "run.t_end_s=0.4",
        "sensors.period_s=0.04",
        'run.outputs=["summary.json"]',
    )
    path = _geo_mission(tmp_path / "m")
    (path.parent / "few.csv").write_text("0.25,0.25\n0.75,0.75\n0.5,0.5\n")
    for extra in ((), ("sensors.csv=few.csv",)):
        m = load_mission(path, overrides=(*fast, *extra))
        bundle = MissionBundle.of(m)
        assert str(tmp_path) not in bundle.text  # no path of this machine travels
        assert dict(bundle.files)["field.geojson"] == (path.parent / "square.geojson").read_bytes()
        with bundle.opened() as again:
            assert again.name == m.name == "paper-example-1"
            assert again.field.polygon.equals(m.field.polygon)
            assert again.sensors.positions_m.tolist() == m.sensors.positions_m.tolist()
            a, b = simulate(m, SimOptions()), simulate(again, SimOptions())
        assert a.total.tolist() == b.total.tolist() and a.sprayed.tolist() == b.sprayed.tolist()
    assert len(again.sensors.positions_m) == 3  # the override's CSV travelled
    (path.parent / "square.geojson").unlink()
    with pytest.raises(ConfigError, match="field.geojson"):
        MissionBundle.of(m)
