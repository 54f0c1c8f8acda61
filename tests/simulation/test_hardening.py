"""The mission boundary against hostile input: files that are not what they claim, scales
float64 cannot grid, runs the machine cannot hold, and rates or results that are wrong in physics.
Each case is a one-line error naming the key, never a traceback, a hang or a silent figure."""

from __future__ import annotations

import math
import os
import tracemalloc
from pathlib import Path

import numpy as np
import pytest

from cropduster.cli.main import main
from cropduster.config import load_mission
from cropduster.errors import ConfigError, ResultError
from cropduster.field import Dirichlet, FieldModel, Grid, Neumann, PointSource, estimate_nbytes
from cropduster.simulation.closed_loop import simulate

ROOT = Path(__file__).resolve().parents[2]
EX1 = ROOT / "missions" / "paper-example-1.toml"
DEMO = ROOT / "missions" / "demo-field.toml"
FAST = (
    "model.nx=20",
    "model.ny=20",
    "model.dt=0.01",
    "run.t_end_s=1.0",
    "sensors.mesh=[9, 9]",
    "sensors.period_s=0.05",
)


def _copy_demo(tmp_path: Path, geojson: str | None = None) -> Path:
    """The demo mission with its GeoJSON field (in model units: tests/job_helpers.py) written to
    tmp_path, optionally pointing at another GeoJSON file."""
    from cropduster.config.tomlwrite import dumps_toml
    from tests.job_helpers import model_units_tree

    text = dumps_toml(model_units_tree())
    if geojson is not None:
        import re

        text = re.sub(r'geojson\s*=\s*"[^"]*"', f'geojson = "{geojson}"', text)
    else:
        (tmp_path / "fields").mkdir(exist_ok=True)
        (tmp_path / "fields" / "demo-field.geojson").write_bytes(
            (ROOT / "missions" / "fields" / "demo-field.geojson").read_bytes()
        )
    p = tmp_path / "demo.toml"
    p.write_text(text)
    return p


def test_mission_with_invalid_utf8_is_a_one_line_error(tmp_path, capsys):
    """One byte 0xED in a mission is a one-line error (exit 2), not a traceback."""
    bad = tmp_path / "bad.toml"
    data = EX1.read_bytes()
    bad.write_bytes(data[:40] + b"\xed" + data[40:])
    assert main(["simulate", str(bad), "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1
    assert "mission" in err and "UTF-8" in err and "0xed at offset 40" in err


@pytest.mark.parametrize(
    ("content", "reason"),
    [
        (b'{"type": "Polygon", "coordinates": [[[149.1, \xed-35.3]]]}', "not UTF-8"),
        (b"[" * 100000, "RecursionError"),
        (b'{"type": "Polygon", "coordinates": ' + b"9" * 5000 + b"}", "ValueError"),
    ],
)
def test_bad_geojson_is_named(tmp_path, content, reason):
    """A GeoJSON side file of invalid UTF-8 or '[' * 100000 is a ConfigError naming
    field.geojson (not a UnicodeDecodeError or RecursionError)."""
    (tmp_path / "bad.geojson").write_bytes(content)
    with pytest.raises(ConfigError, match=reason) as e:
        load_mission(_copy_demo(tmp_path, "bad.geojson"))
    assert e.value.key == "field.geojson"


@pytest.mark.parametrize("special", ["/dev/zero", "fifo", "directory"])
def test_side_files_must_be_regular_files(tmp_path, special):
    """A side file must be a regular file: reading geojson = "/dev/zero" would grow without end
    and a FIFO would block the reader for ever."""
    if special == "fifo":
        target = tmp_path / "pipe"
        os.mkfifo(target)
    elif special == "directory":
        target = tmp_path / "dir"
        target.mkdir()
    else:
        target = Path(special)
    with pytest.raises(ConfigError, match="not a regular file") as e:
        load_mission(_copy_demo(tmp_path, str(target)))
    assert e.value.key == "field.geojson"


def test_side_files_have_a_size_limit(tmp_path):
    from cropduster.config.readers import MAX_SIDE_FILE_BYTES

    big = tmp_path / "big.geojson"
    with open(big, "wb") as fh:  # sparse: no disk used
        fh.truncate(MAX_SIDE_FILE_BYTES + 1)
    with pytest.raises(ConfigError, match="larger than"):
        load_mission(_copy_demo(tmp_path, str(big)))
    csv = tmp_path / "s.csv"
    csv.write_bytes(b"x_m,y_m\n0.5,\xff0.5\n")
    with pytest.raises(ConfigError, match="not UTF-8") as e:
        load_mission(_csv_mission(tmp_path, csv))
    assert e.value.key == "sensors.csv"


def _csv_mission(tmp_path: Path, csv: Path) -> Path:
    text = EX1.read_text()
    import re

    text = re.sub(r"mesh\s*=\s*\[[^\]]*\]", f'csv = "{csv}"', text)
    p = tmp_path / "csv.toml"
    p.write_text(text)
    return p


@pytest.mark.parametrize(
    ("override", "key"),
    [
        ("field.scale_m=1e-300", "field.scale_m"),  # OverflowError at -4.0/h**2 before
        ("field.scale_m=1e300", "field.scale_m"),
        ("field.polygon_m=[[0, 0], [1e300, 0], [1e300, 1e300], [0, 1e300]]", "field.polygon_m"),
    ],
)
def test_scales_float64_cannot_grid_are_refused(override, key):
    """Scales whose grid overflows float64 (in field/operators.py) are refused at validation."""
    with pytest.raises(ConfigError) as e:
        load_mission(EX1, (override,))
    assert e.value.key == key


def test_a_model_the_machine_cannot_hold_is_refused_unless_the_limit_is_raised():
    """nx = ny = 4096 would allocate 5 GiB in field/history.py: refused below run.max_memory_mb."""
    huge = ("model.nx=4096", "model.ny=4096", "model.alpha=0.7")
    with pytest.raises(ConfigError, match="run.max_memory_mb") as e:
        load_mission(EX1, huge)
    assert e.value.key == "model.nx, model.ny"
    m = load_mission(EX1, (*huge, "run.max_memory_mb=100000"))  # validated, not built
    assert m.run.max_memory_mb == 100000


@pytest.mark.parametrize(
    ("n", "alpha", "beta", "history"),
    [(120, 1.0, 2.0, "fast"), (120, 0.7, 2.0, "fast"), (120, 0.5, 1.5, "fast"), (60, 0.7, 2.0, "exact")],
)
def test_memory_estimate_is_within_a_factor_of_two_of_the_measured_peak(n, alpha, beta, history):
    steps, dt = (200 if history == "exact" else 10), 0.002  # only the exact history grows
    kw = dict(alpha=alpha, beta=beta, history=history, dt=dt, tolerance=1e-9, horizon=200.0)
    est = estimate_nbytes(n, n, steps=steps, **kw)
    FieldModel(
        Grid(n, n),
        diffusivity=0.01,
        dt=dt,
        alpha=alpha,
        beta=beta,
        boundary=Dirichlet(0.0) if beta < 2 else Neumann(),
        source=PointSource((0.5, 0.5), 1.0),
        history=history,
        horizon=200.0,
    ).step()
    tracemalloc.start()  # after a first model: numba's compilation is not the model's memory
    m = FieldModel(
        Grid(n, n),
        diffusivity=0.01,
        dt=dt,
        alpha=alpha,
        beta=beta,
        boundary=Dirichlet(0.0) if beta < 2 else Neumann(),
        source=PointSource((0.5, 0.5), 1.0),
        history=history,
        horizon=200.0,
    )
    for _ in range(steps):
        m.step()
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    assert peak / 2 <= est <= 2 * peak


@pytest.mark.parametrize("override", ["run.t_end_s=1e12", "model.dt=1e-300"])
def test_a_run_of_too_many_steps_is_refused_unless_the_limit_is_raised(override):
    """t_end = 1e12 or dt = 1e-300 would run for hours: refused above run.max_steps."""
    with pytest.raises(ConfigError, match="run.max_steps") as e:
        load_mission(EX1, (override,))
    assert e.value.key == "run.t_end_s, model.dt"
    m = load_mission(EX1, ("run.t_end_s=12.0", "run.max_steps=100000"))  # 6000 steps: under it
    with pytest.raises(ConfigError, match="run.max_steps"):
        load_mission(EX1, ("run.t_end_s=12.0", "run.max_steps=5999"))
    assert m.run.max_steps == 100000


def test_a_negative_source_rate_between_the_validation_samples_stops_the_run():
    """A rate negative only near t = 0.05 passes the 65 validation samples; every step's rate is
    checked, so the run stops there instead of ending with a negative density."""
    fast = tuple(o for o in FAST if not o.startswith("run.t_end_s"))  # Example I's t_end = 6
    m = load_mission(EX1, (*fast, 'sources[0].rate="-1000*exp(-1e6*(t-0.05)**2)"'))
    with pytest.raises(ConfigError) as e:
        simulate(m)
    assert e.value.key == "sources[0].rate"
    # the first step whose rate is negative (exp(-900) underflows to 0 at t = 0.02: -0.0 is fine)
    first = next(k / 100 for k in range(1, 601) if -1000 * math.exp(-1e6 * (k / 100 - 0.05) ** 2) < 0)
    assert first == 0.03
    assert f"t={first:g})" in e.value.reason and "must be finite and >= 0" in e.value.reason


def test_an_absurd_result_is_an_error_not_a_figure():
    """rate = "1e300" stops the run with a ResultError, not a peak of 3.3e303."""
    m = load_mission(EX1, (*FAST, 'sources[0].rate="1e300"'))
    with np.errstate(all="ignore"), pytest.raises(ResultError, match="model t = 0.01"):
        simulate(m)  # numpy's default (warn, not raise) as in production


def test_a_non_finite_density_stops_the_field_model():
    m = FieldModel(
        Grid(10, 10),
        diffusivity=0.01,
        dt=0.01,
        source=PointSource((0.5, 0.5), lambda t: 1.0 if t < 0.015 else 1e308),
    )
    m.step()
    assert math.isfinite(m.amount())
    with np.errstate(all="ignore"), pytest.raises(ResultError):
        m.step()


@pytest.mark.parametrize(
    ("name", "content", "reason"),
    [
        ("deep.plan", b'{"a":' * 5000, "RecursionError"),
        ("digits.plan", b'{"x": ' + b"9" * 5000 + b"}", "ValueError"),
        ("bad.plan", b'{"fileType": "Plan\xed"}', "not UTF-8"),
    ],
)
def test_bad_plan_files_are_named(tmp_path, name, content, reason):
    """The flight-plan reader (QGC .plan JSON) names deep recursion, 4300-digit numbers and bad
    UTF-8 as MissionFileErrors, as the side-file readers do."""
    from cropduster.missionfiles import read_mission_file
    from cropduster.missionfiles.items import MissionFileError

    (tmp_path / name).write_bytes(content)
    with pytest.raises(MissionFileError, match=reason):
        read_mission_file(tmp_path / name)
    with pytest.raises(MissionFileError, match="not a regular file"):
        read_mission_file("/dev/zero")  # read as a whole before: it never ends
